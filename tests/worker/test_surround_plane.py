"""Plane refinement of synthesized depth (worker.surround_plane and depth synthesis's use of it)."""

from __future__ import annotations

import numpy as np
from superpixel_scenes import block_superpixels, samples_in

from worker.artifacts import SOURCE_SYNTH
from worker.stages.depth_synthesis import Config, synthesize_image
from worker.surround_plane import (
    adjacency_lists,
    fit_inverse_depth_plane,
    plane_depths,
    ring_neighbors,
    surrounds,
)

PLANE = (0.002, -0.001, 0.1)  # 1/z = a·x + b·y + c: a slanted wall at depth 6–11 over 120×80 px


def plane_depth(x: float, y: float) -> float:
    a, b, c = PLANE
    return 1.0 / (a * x + b * y + c)


def test_fit_recovers_a_plane_and_refuses_two_surfaces() -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 100, (60, 2))
    z = np.array([plane_depth(x, y) for x, y in xy])
    z_noisy = z * (1 + rng.normal(0, 0.002, len(z)))
    np.testing.assert_allclose(fit_inverse_depth_plane(xy, z, 0.01), PLANE, rtol=1e-9)
    assert fit_inverse_depth_plane(xy, z_noisy, 0.01) is not None
    two = np.where(xy[:, 0] < 50, z, 0.5 * z)  # half the samples on a surface twice as near
    assert fit_inverse_depth_plane(xy, two, 0.01) is None
    assert fit_inverse_depth_plane(xy[:2], z[:2], 0.01) is None
    collinear = np.column_stack([xy[:, 0], xy[:, 0]])
    assert fit_inverse_depth_plane(collinear, z, 0.01) is None


def test_surrounds_needs_neighbours_on_every_side() -> None:
    c = np.array([0.0, 0.0])
    ring = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float)
    assert surrounds(c, ring)
    assert not surrounds(c, ring[:2])
    assert not surrounds(c, np.array([[1, 0], [1, 1], [1, -1]], float))  # all on one side


def test_ring_neighbors_on_a_block_grid() -> None:
    sp = block_superpixels(50, 50, 10)  # 5×5 blocks
    adj = adjacency_lists(np.asarray(sp.adjacency, np.int64), sp.count)
    assert set(ring_neighbors(12, adj, 1).tolist()) == {7, 11, 13, 17}
    assert len(ring_neighbors(12, adj, 2)) == 12  # the 4-connected diamond of radius 2


def wall_with_holes() -> tuple[np.ndarray, object, object, list[int], list[int]]:
    """80×120 image of 10-px blocks on the slanted PLANE, uniform grey (so depth synthesis may pick
    any source); reconstructed everywhere but a window of 2×2 blocks in the middle and one corner
    block."""
    sp = block_superpixels(80, 120, 10)
    img = np.full((80, 120, 3), 128, np.uint8)
    window = [3 * 12 + 5, 3 * 12 + 6, 4 * 12 + 5, 4 * 12 + 6]
    corner = [0]
    known = [s for s in range(sp.count) if s not in window + corner]
    samples = samples_in(sp, known, lambda s, x, y: plane_depth(x, y))
    return img, sp, samples, window, corner


def synthesized_by_owner(res, sp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    synth = res.samples.source == SOURCE_SYNTH
    xy = res.samples.xy[synth].astype(np.float64)
    px = np.rint(xy).astype(int)
    return sp.labels[px[:, 1], px[:, 0]], xy, res.samples.depth[synth].astype(np.float64)


def test_window_in_a_planar_wall_gets_the_walls_plane() -> None:
    img, sp, samples, window, corner = wall_with_holes()
    res, stats = synthesize_image(img, sp, samples, Config())
    owner, xy, d = synthesized_by_owner(res, sp)
    truth = np.array([plane_depth(x, y) for x, y in xy])
    inside = np.isin(owner, window)
    assert inside.sum() == 12 * len(window)
    np.testing.assert_allclose(d[inside], truth[inside], rtol=1e-5)
    assert stats["plane_filled"] == len(window)  # the corner block is not surrounded
    # the thesis's interpolation alone is off the plane (it is fronto-parallel around its sources)
    res0, stats0 = synthesize_image(img, sp, samples, Config(plane_tolerance=0.0))
    owner0, xy0, d0 = synthesized_by_owner(res0, sp)
    truth0 = np.array([plane_depth(x, y) for x, y in xy0])
    win0 = np.isin(owner0, window)
    assert stats0["plane_filled"] == 0
    assert np.max(np.abs(d0[win0] / truth0[win0] - 1)) > 1e-3
    # the corner keeps the thesis's value in both runs
    np.testing.assert_array_equal(d[owner == corner[0]], d0[owner0 == corner[0]])


def test_non_planar_surroundings_keep_the_thesis_depth() -> None:
    sp = block_superpixels(80, 120, 10)
    img = np.full((80, 120, 3), 128, np.uint8)
    col = np.arange(sp.count) % 12
    window = [3 * 12 + 5, 3 * 12 + 6, 4 * 12 + 5, 4 * 12 + 6]
    known = [s for s in range(sp.count) if s not in window]
    # a step: left of column 6 at depth 10, right of it at depth 5 (two surfaces meet at the window)
    samples = samples_in(sp, known, lambda s, x, y: 10.0 if col[s] < 6 else 5.0)
    _, stats = synthesize_image(img, sp, samples, Config())
    assert stats["plane_filled"] == 0


def test_plane_depths_refuses_extrapolation_beyond_the_surroundings() -> None:
    sp = block_superpixels(50, 50, 10)
    adj = adjacency_lists(np.asarray(sp.adjacency, np.int64), sp.count)
    known = [s for s in range(sp.count) if s != 12]
    smp = samples_in(sp, known, lambda s, x, y: plane_depth(x, y))
    sid = sp.labels[np.rint(smp.xy[:, 1]).astype(int), np.rint(smp.xy[:, 0]).astype(int)].astype(np.int64)
    order = np.argsort(sid, kind="stable")
    off = np.zeros(sp.count + 1, np.int64)
    np.cumsum(np.bincount(sid, minlength=sp.count), out=off[1:])
    xy, z = smp.xy[order].astype(np.float64), smp.depth[order].astype(np.float64)
    inside = np.array([[22.0, 24.0], [27.0, 21.0]])
    got = plane_depths(12, inside, np.array([24.5, 24.5]), adj, xy, z, off, 0.01, 3)
    assert got is not None
    np.testing.assert_allclose(got, [plane_depth(*p) for p in inside], rtol=1e-5)
    far = np.array([[400.0, 400.0]])  # a "target pixel" far outside: the plane would be extrapolated
    assert plane_depths(12, far, np.array([24.5, 24.5]), adj, xy, z, off, 0.01, 3) is None
