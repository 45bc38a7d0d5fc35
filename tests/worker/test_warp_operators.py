"""Local shape-preserving warp operators: identity, similarity covariance, known answer, degenerate cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from proto.cameras import Camera, intrinsics_from_fov, look_at
from worker.artifacts import (
    SOURCE_MVS,
    SP_UNUSABLE,
    Calibration,
    DepthSamples,
    ImageSamples,
    ImageSuperpixels,
    ImageSynthesis,
    Ingested,
    Superpixels,
    Synthesis,
)
from worker.stages import warp_operators
from worker.warp_math import (
    WarpParams,
    compute_image_warp,
    rest_grid,
    similarity_rows,
    warped_vertices,
)


def block_labels(h: int, w: int, bh: int, bw: int) -> np.ndarray:
    """Rectangular superpixels of bh × bw pixels, row-major ids."""
    ncols = -(-w // bw)
    return ((np.arange(h)[:, None] // bh) * ncols + (np.arange(w)[None, :] // bw)).astype(np.int32)


def as_complex(xy: np.ndarray) -> np.ndarray:
    return xy[:, 0].astype(np.float64) + 1j * xy[:, 1].astype(np.float64)


def operator_of(warp, s: int) -> tuple[np.ndarray, np.ndarray]:
    """(n_v, n_s) operator block of superpixel s and its sample indices."""
    idx = warp.sample_index[warp.sample_offset[s]:warp.sample_offset[s + 1]]
    n_v = int(warp.vertex_offset[s + 1] - warp.vertex_offset[s])
    W = warp.operators[warp.operator_offset[s]:warp.operator_offset[s + 1]].reshape(n_v, len(idx))
    return W, idx


layouts = st.tuples(st.integers(30, 90), st.integers(30, 90), st.integers(8, 30), st.integers(8, 30))


@settings(max_examples=30, deadline=None)
@given(layout=layouts, n=st.integers(1, 400), cell=st.sampled_from([5.0, 7.5, 10.0, 12.0]),
       interp=st.sampled_from(["bilinear", "barycentric"]), seed=st.integers(0, 2**31 - 1))
def test_input_view_gives_identity_warp(layout, n, cell, interp, seed):
    h, w, bh, bw = layout
    rng = np.random.default_rng(seed)
    xy = np.column_stack([rng.uniform(-0.5, w - 0.5, n), rng.uniform(-0.5, h - 0.5, n)])
    warp, stats = compute_image_warp(block_labels(h, w, bh, bw), xy,
                                     WarpParams(cell_size=cell, interpolation=interp))
    v = warped_vertices(warp, as_complex(xy))
    assert np.all(np.isfinite(v))
    assert np.abs(v - rest_grid(warp)).max(initial=0.0) < 2e-3  # pixels (complex64 operators)
    assert stats.worst_condition_number <= 1e6


@settings(max_examples=30, deadline=None)
@given(layout=layouts, n=st.integers(2, 400), scale=st.floats(0.3, 3.0), angle=st.floats(-np.pi, np.pi),
       shift=st.tuples(st.floats(-500, 500), st.floats(-500, 500)), seed=st.integers(0, 2**31 - 1))
def test_similarity_of_all_samples_moves_grid_by_that_similarity(layout, n, scale, angle, shift, seed):
    h, w, bh, bw = layout
    rng = np.random.default_rng(seed)
    xy = np.column_stack([rng.uniform(0, w - 1, n), rng.uniform(0, h - 1, n)])
    warp, _ = compute_image_warp(block_labels(h, w, bh, bw), xy, WarpParams())
    a, b = scale * np.exp(1j * angle), complex(*shift)
    v = warped_vertices(warp, a * as_complex(xy) + b)
    expected = a * rest_grid(warp) + b
    assert np.abs(v - expected).max(initial=0.0) < 1e-5 * (1 + np.abs(expected).max(initial=0.0))


def test_operator_rows_sum_to_one_so_translations_carry_over():
    rng = np.random.default_rng(3)
    xy = np.column_stack([rng.uniform(0, 99, 500), rng.uniform(0, 59, 500)])
    warp, _ = compute_image_warp(block_labels(60, 100, 20, 20), xy, WarpParams())
    for s in range(15):
        W, _ = operator_of(warp, s)
        np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-5)


def test_similarity_term_vanishes_exactly_on_similarities_of_the_rest_grid():
    rows = similarity_rows(4, 3)
    jj, ii = np.divmod(np.arange(12), 4)
    rest = ii + 1j * jj
    assert rows.shape == (2 * 3 * 2, 12)
    np.testing.assert_allclose(rows @ ((0.7 - 1.1j) * rest + 3 + 2j), 0, atol=1e-12)
    assert np.abs(rows @ (rest.real + 2j * rest.imag)).max() > 0.1  # a non-similar stretch costs energy


def test_fronto_parallel_plane_warps_like_its_true_reprojection():
    """Known answer: a plane parallel to the image under a sideways/forward move maps by a similarity."""
    w, h = 160, 120
    K = intrinsics_from_fov(np.deg2rad(60), w, h)
    cam = Camera(K=K, R=np.eye(3), t=np.zeros(3), width=w, height=h)
    novel_c = np.array([0.3, -0.1, 0.5])
    novel = Camera(K=K, R=np.eye(3), t=-novel_c, width=w, height=h)
    depth = 5.0
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(0, w - 1, 2000), rng.uniform(0, h - 1, 2000)])
    q_xy, _ = novel.project(cam.backproject(xy, np.full(len(xy), depth)))
    warp, _ = compute_image_warp(block_labels(h, w, 20, 20), xy, WarpParams())
    rest = rest_grid(warp)
    truth_xy, _ = novel.project(cam.backproject(np.column_stack([rest.real, rest.imag]),
                                                np.full(len(rest), depth)))
    v = warped_vertices(warp, as_complex(q_xy))
    assert np.abs(v - as_complex(truth_xy)).max() < 1e-3


def test_slanted_plane_error_is_sub_pixel():
    """A slanted plane (a homography, not a similarity) is still followed to well under a pixel."""
    w, h = 200, 150
    K = intrinsics_from_fov(np.deg2rad(60), w, h)
    cam = Camera(K=K, R=np.eye(3), t=np.zeros(3), width=w, height=h)
    centre = np.array([0.4, 0.0, 0.0])
    novel = Camera(K=K, R=look_at(centre, np.array([0.0, 0.0, 6.0])), t=np.zeros(3), width=w, height=h)
    novel = Camera(K=K, R=novel.R, t=-novel.R @ centre, width=w, height=h)
    rng = np.random.default_rng(1)
    xy = np.column_stack([rng.uniform(0, w - 1, 6000), rng.uniform(0, h - 1, 6000)])

    def plane_depth(p):  # depth varies across the image: 4 m on the left, 8 m on the right
        return 4.0 + 4.0 * p[:, 0] / w

    q_xy, _ = novel.project(cam.backproject(xy, plane_depth(xy)))
    warp, _ = compute_image_warp(block_labels(h, w, 20, 20), xy, WarpParams())
    rest = rest_grid(warp)
    rest_xy = np.column_stack([rest.real, rest.imag])
    truth, _ = novel.project(cam.backproject(rest_xy, plane_depth(rest_xy)))
    err = np.abs(warped_vertices(warp, as_complex(q_xy)) - as_complex(truth))
    assert np.median(err) < 0.25 and err.max() < 1.5


# --- degenerate superpixels -----------------------------------------------------------------------


def _with_neighbours(own_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Labels of 3×3 blocks of 20 px, the given samples in the centre block, 10 spread samples in each
    of the other blocks. Returns (labels, samples, centre superpixel id)."""
    labels = block_labels(60, 60, 20, 20)
    rng = np.random.default_rng(7)
    others = [np.column_stack([rng.uniform(bx * 20, bx * 20 + 19, 10),
                               rng.uniform(by * 20, by * 20 + 19, 10)])
              for by in range(3) for bx in range(3) if (bx, by) != (1, 1)]
    return labels, np.vstack([np.asarray(own_xy, float)] + others), 4


DEGENERATE = {
    "one sample": [[30.0, 30.0]],
    "two samples": [[24.0, 27.0], [35.0, 31.0]],
    "collinear": [[21.0, 22.0], [25.0, 26.0], [29.0, 30.0], [37.0, 38.0]],
    "coincident": [[28.0, 33.0]] * 5,
    "nearly coincident": [[28.0, 33.0], [28.0 + 1e-6, 33.0], [28.0, 33.0 - 1e-6]],
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
def test_degenerate_superpixel_has_finite_well_conditioned_operator(case):
    labels, xy, s = _with_neighbours(np.array(DEGENERATE[case]))
    warp, stats = compute_image_warp(labels, xy, WarpParams())
    assert warp.grid_shape[s].tolist() == [3, 3]
    W, idx = operator_of(warp, s)
    assert np.all(np.isfinite(W))
    assert 0 < warp.condition_numbers[s] <= 1e6
    assert stats.worst_condition_number <= 1e6
    z = as_complex(xy)
    # the input view still gives the rest grid, and a similarity still moves it rigidly
    np.testing.assert_allclose(W @ z[idx], rest_grid(warp)[warp.vertex_offset[s]:warp.vertex_offset[s + 1]],
                               atol=2e-3)
    a, b = 0.8 * np.exp(0.3j), 12 - 7j
    np.testing.assert_allclose(W @ (a * z[idx] + b),
                               a * rest_grid(warp)[warp.vertex_offset[s]:warp.vertex_offset[s + 1]] + b,
                               atol=2e-3)


@pytest.mark.parametrize("case", ["one sample", "coincident"])
def test_degenerate_superpixel_keeps_its_own_sample_where_it_reprojects(case):
    labels, xy, s = _with_neighbours(np.array(DEGENERATE[case]))
    warp, stats = compute_image_warp(labels, xy, WarpParams())
    assert stats.n_borrowed == 1
    W, idx = operator_of(warp, s)
    q = as_complex(xy).copy()
    q[: len(DEGENERATE[case])] += 4 + 3j  # the superpixel's own samples move by 5 px, the neighbours stay
    v = W @ q[idx]
    rest = rest_grid(warp)[warp.vertex_offset[s]:warp.vertex_offset[s + 1]]
    # the grid follows its own sample (vertex average moves nearly by the full displacement) and stays rigid
    assert abs((v - rest).mean() - (4 + 3j)) < 0.5
    assert np.abs((v - rest) - (v - rest).mean()).max() < 0.5


def test_image_with_a_single_sample_position_marks_superpixels_unusable_not_nan():
    labels = block_labels(40, 40, 20, 20)
    warp, stats = compute_image_warp(labels, np.array([[10.0, 10.0]] * 3), WarpParams())
    assert stats.n_usable == 0 and stats.n_no_samples == 3 and stats.n_degenerate_unusable == 1
    assert np.all(warp.grid_shape == 0) and len(warp.operators) == 0
    assert np.all(np.isfinite(warp.condition_numbers))


def test_no_samples_or_no_superpixels_is_finite():
    warp, stats = compute_image_warp(block_labels(40, 40, 20, 20), np.zeros((0, 2)), WarpParams())
    assert stats.n_usable == 0 and np.all(warp.grid_shape == 0)
    assert warp.vertex_offset.tolist() == [0] * 5
    nan_xy = np.array([[np.nan, 3.0], [np.inf, 1.0], [-50.0, 2.0]])
    warp, stats = compute_image_warp(block_labels(40, 40, 20, 20), nan_xy, WarpParams())
    assert stats.n_usable == 0


def test_samples_are_capped_and_spread_over_the_cells():
    labels = np.zeros((30, 30), np.int32)
    rng = np.random.default_rng(2)
    crowd = np.column_stack([rng.uniform(0, 9, 500), rng.uniform(0, 9, 500)])  # top-left cell
    lone = np.array([[25.0, 25.0], [25.0, 5.0], [5.0, 25.0]])  # one in each of three other corner cells
    xy = np.vstack([crowd, lone])
    warp, _ = compute_image_warp(labels, xy, WarpParams(cell_size=10.0, max_samples=24))
    idx = warp.sample_index[warp.sample_offset[0]:warp.sample_offset[1]]
    assert len(idx) == 24
    assert {500, 501, 502} <= set(idx.tolist())


def test_upstream_unusable_superpixels_get_no_operator():
    rng = np.random.default_rng(4)
    xy = np.column_stack([rng.uniform(0, 59, 300), rng.uniform(0, 39, 300)])
    usable = np.ones(6, bool)
    usable[2] = False
    warp, stats = compute_image_warp(block_labels(40, 60, 20, 20), xy, WarpParams(), usable=usable)
    assert warp.grid_shape[2].tolist() == [0, 0] and stats.n_usable == 5
    assert warp.vertex_offset[3] == warp.vertex_offset[2]


def test_invalid_parameters_are_refused_with_the_field_name():
    with pytest.raises(ValueError, match="cell_size"):
        compute_image_warp(block_labels(20, 20, 10, 10), np.zeros((0, 2)), WarpParams(cell_size=0))
    with pytest.raises(ValueError, match="interpolation"):
        compute_image_warp(block_labels(20, 20, 10, 10), np.zeros((0, 2)), WarpParams(interpolation="x"))


# --- the stage ------------------------------------------------------------------------------------


def _fake_inputs(registered: bool = True):
    """Two 64×96 images, a fake Synthesis built from the depth samples (all flags 0)."""
    rng = np.random.default_rng(5)
    h, w = 64, 96
    labels = block_labels(h, w, 16, 16)
    K = intrinsics_from_fov(1.0, w, h)
    cams = [Camera(K=K, R=np.eye(3), t=np.zeros(3), width=w, height=h), None if not registered else
            Camera(K=K, R=np.eye(3), t=np.array([0.1, 0, 0]), width=w, height=h)]
    samples = []
    for _ in range(2):
        m = 400
        samples.append(ImageSamples(
            xy=np.column_stack([rng.uniform(0, w - 1, m), rng.uniform(0, h - 1, m)]).astype(np.float32),
            depth=np.full(m, 3.0, np.float32), source=np.full(m, SOURCE_MVS, np.uint8),
            point_id=np.full(m, -1, np.int64)))
    depth_samples = DepthSamples(images=samples)
    S = int(labels.max()) + 1
    flags = [np.zeros(S, np.uint8), np.zeros(S, np.uint8)]
    flags[0][3] = SP_UNUSABLE
    synthesis = Synthesis(images=[ImageSynthesis(sp_flags=f, samples=s)
                                  for f, s in zip(flags, depth_samples.images, strict=True)])
    ingest = Ingested(names=["a.jpg", "b.jpg"], images=[np.zeros((h, w, 3), np.uint8)] * 2,
                      original_paths=["a.jpg", "b.jpg"], original_sizes=[(w, h)] * 2)
    calib = Calibration(cameras=cams, points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.uint8),
                        observations=[])
    sps = Superpixels(images=[ImageSuperpixels(labels=labels, adjacency=np.zeros((0, 2), np.int32))] * 2)
    return dict(ingest=ingest, calibrate=calib, superpixels=sps, depth_synthesis=synthesis)


def _run_stage(config, deps):
    st_ = warp_operators.stage(config)
    assert st_.deps == ("ingest", "calibrate", "superpixels", "depth_synthesis")
    n = st_.count(**deps)
    return st_.merge(config, [st_.per_image(config, i, **deps) for i in range(n)], **deps)


def test_stage_warps_every_usable_superpixel_of_registered_images():
    deps = _fake_inputs(registered=False)
    warps = _run_stage(warp_operators.Config(), deps)
    a, b = warps.images
    assert a.grid_shape[3].tolist() == [0, 0]  # flagged SP_UNUSABLE by synthesis
    assert (a.grid_shape[:, 0] > 0).sum() == 23
    assert np.all(b.grid_shape == 0) and len(b.operators) == 0  # unregistered
    assert a.operators.dtype == np.complex64 and a.sample_index.dtype == np.int32
    assert a.sample_index.max() < len(deps["depth_synthesis"].images[0].samples.xy)
    assert 0 < warps.stats["worst_condition_number"] <= 1e6
    assert warps.stats["usable"] == 23


def test_stage_options_reach_the_math():
    deps = _fake_inputs()
    coarse = _run_stage(warp_operators.Config(cell_size=16.0), deps)
    fine = _run_stage(warp_operators.Config(cell_size=4.0), deps)
    assert coarse.stats["triangles"] < fine.stats["triangles"]
    assert coarse.images[0].cell_size == 16.0


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 4), jitter=st.sampled_from([0.0, 1e-9, 1e-3, 0.3, 5.0]),
       base=st.tuples(st.floats(21, 38), st.floats(21, 38)), seed=st.integers(0, 2**31 - 1))
def test_few_or_clustered_samples_stay_finite_and_well_conditioned(n, jitter, base, seed):
    rng = np.random.default_rng(seed)
    own = np.asarray(base) + jitter * rng.standard_normal((n, 2))
    labels, xy, s = _with_neighbours(np.clip(own, 20, 39.4))
    warp, stats = compute_image_warp(labels, xy, WarpParams())
    assert np.all(np.isfinite(warp.operators)) and stats.worst_condition_number <= 1e6
    assert warp.grid_shape[s, 0] > 0
    z = as_complex(xy)
    v = warped_vertices(warp, (1.2 - 0.4j) * z + 3)
    assert np.abs(v - ((1.2 - 0.4j) * rest_grid(warp) + 3)).max() < 1e-2
