"""Depth-outlier rejection of the warp fit (worker.warp_math.max_depth_deviation).

A superpixel with one sample on the far side of a depth edge (or an MVS outlier) must still move
rigidly with its dominant surface: with the rejection, a novel view that translates every inlier
sample moves the whole grid by that translation, whatever the outlier does.
"""

from __future__ import annotations

import numpy as np

from worker.warp_math import WarpParams, compute_image_warp, reject_depth_outliers, warped_vertices


def one_superpixel() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 30×30 image that is one superpixel, a 5×5 lattice of samples at depth 4 and one at depth 1."""
    labels = np.zeros((30, 30), np.int32)
    g = np.arange(3.0, 28.0, 6.0)
    xy = np.array([(x, y) for y in g for x in g] + [(14.0, 14.0)])
    depth = np.full(len(xy), 4.0)
    depth[-1] = 1.0
    return labels, xy, depth


def test_reject_depth_outliers_marks_only_the_outlier() -> None:
    _, xy, depth = one_superpixel()
    sp = np.zeros(len(xy), np.int64)
    out = reject_depth_outliers(sp, depth, 1, 0.1)
    assert out[-1] == -1 and np.all(out[:-1] == 0)
    depth_nan = depth.copy()
    depth_nan[0] = np.nan
    assert reject_depth_outliers(sp, depth_nan, 1, 0.1)[0] == -1


def test_outlier_sample_no_longer_shears_the_grid() -> None:
    labels, xy, depth = one_superpixel()
    z = xy[:, 0] + 1j * xy[:, 1]
    # novel view: inliers shift by 5 px, the near outlier by 20 px (4× the parallax)
    q = z + 5.0
    q[-1] = z[-1] + 20.0
    params = WarpParams(max_depth_deviation=0.1)
    warp, _ = compute_image_warp(labels, xy, params, sample_depth=depth)
    cols = np.asarray(warp.sample_index)
    assert len(xy) - 1 not in cols  # the outlier is not an operator sample
    moved = warped_vertices(warp, q)
    unmoved = warped_vertices(warp, z)
    np.testing.assert_allclose(moved - unmoved, 5.0, atol=1e-3)
    # without rejection the same outlier drags the grid
    warp_all, _ = compute_image_warp(labels, xy, WarpParams(), sample_depth=depth)
    shift = warped_vertices(warp_all, q) - warped_vertices(warp_all, z)
    assert np.max(np.abs(shift - 5.0)) > 0.5
