"""Seam samples of the warp fit (worker.warp_math.WarpParams.seam_samples)."""

from __future__ import annotations

import numpy as np

from worker.warp_math import (
    WarpParams,
    compute_image_warp,
    median_sample_depth,
    seam_candidates,
    warped_vertices,
)


def two_halves(right_depth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 20×40 image: superpixel 0 the left half, 1 the right half; a 2-px lattice of samples, the
    left at depth 4, the right at `right_depth`."""
    labels = np.zeros((20, 40), np.int32)
    labels[:, 20:] = 1
    ys, xs = np.mgrid[1:20:2, 1:40:2]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    depth = np.where(xy[:, 0] < 19.5, 4.0, right_depth)
    return labels, xy, depth


def own_and_seam(warp, labels, xy) -> list[tuple[set[int], set[int]]]:
    """Per superpixel: (superpixels owning its fit samples, those samples' x positions)."""
    out = []
    for s in range(2):
        idx = warp.sample_index[warp.sample_offset[s]:warp.sample_offset[s + 1]]
        px = np.rint(xy[idx]).astype(int)
        out.append((set(labels[px[:, 1], px[:, 0]].tolist()), set(xy[idx, 0].tolist())))
    return out


def test_close_depth_neighbours_lend_their_border_samples() -> None:
    labels, xy, depth = two_halves(4.1)
    params = WarpParams(seam_samples=8, seam_radius=3.0, max_depth_deviation=0.1)
    warp, _ = compute_image_warp(labels, xy, params, sample_depth=depth)
    (owners0, xs0), (owners1, xs1) = own_and_seam(warp, labels, xy)
    assert owners0 == {0, 1} and owners1 == {0, 1}
    # borrowed samples lie within 3 px of the border (x = 19.5)
    assert max(xs0) <= 22.5 and min(xs1) >= 16.5
    off = np.diff(warp.sample_offset)
    warp0, _ = compute_image_warp(labels, xy, WarpParams(max_depth_deviation=0.1), sample_depth=depth)
    assert np.all(off <= np.diff(warp0.sample_offset) + 8) and np.all(off > np.diff(warp0.sample_offset))


def test_other_depth_neighbours_lend_nothing() -> None:
    labels, xy, depth = two_halves(8.0)  # a depth edge between the halves
    params = WarpParams(seam_samples=8, max_depth_deviation=0.1)
    warp, _ = compute_image_warp(labels, xy, params, sample_depth=depth)
    (owners0, _), (owners1, _) = own_and_seam(warp, labels, xy)
    assert owners0 == {0} and owners1 == {1}


def test_operators_keep_their_invariants_with_seam_samples() -> None:
    labels, xy, depth = two_halves(4.1)
    warp, _ = compute_image_warp(labels, xy, WarpParams(seam_samples=8, max_depth_deviation=0.1),
                                 sample_depth=depth)
    z = xy[:, 0] + 1j * xy[:, 1]
    rest = warped_vertices(warp, z)
    a, b = 0.9 * np.exp(0.2j), 3.0 - 2.0j
    np.testing.assert_allclose(warped_vertices(warp, a * z + b), a * rest + b, atol=1e-4)


def test_seam_candidates_respect_radius_and_depth() -> None:
    labels, xy, depth = two_halves(4.1)
    sp = labels[np.rint(xy[:, 1]).astype(int), np.rint(xy[:, 0]).astype(int)].astype(np.int64)
    med = median_sample_depth(sp, depth, 2)
    m, s = seam_candidates(labels, xy, sp, med, depth, 2.0, 0.1)
    assert np.all(s != sp[m])
    assert np.all(np.abs(xy[m, 0] - 19.5) <= 2.5)
    m2, _ = seam_candidates(labels, xy, sp, med, depth, 2.0, 0.01)  # 4 vs 4.1: beyond 1 %
    assert len(m2) == 0
