"""Depth synthesis on hand-built superpixel scenes: who gets depth, which depth, what stays a hole."""

from __future__ import annotations

import numpy as np
import pytest
from superpixel_scenes import block_superpixels, empty_samples, samples_in

from worker.artifacts import (
    SOURCE_SKY,
    SOURCE_SYNTH,
    SP_FILLED,
    SP_HOLE,
    SP_SKY,
    SP_TARGET,
    SP_UNUSABLE,
    ImageSamples,
)
from worker.descriptors import chi2_pairs, lab_histograms
from worker.stages.depth_synthesis import (
    Config,
    depth_histogram_test,
    interpolate_inverse_depth,
    naive_fill,
    synthesize_image,
    target_mask,
)

RED = (200, 40, 40)
GREEN = (40, 150, 50)


def wall_and_tree():
    """80×120 image of 10-px blocks (8 rows × 12 cols): left half a red wall at depth 10, right half a
    green tree at depth 4. The wall is reconstructed everywhere but two blocks; the tree only in its
    two leftmost block columns of the top two rows."""
    sp = block_superpixels(80, 120, 10)
    img = np.zeros((80, 120, 3), np.uint8)
    img[:, :60] = RED
    img[:, 60:] = GREEN
    col = np.arange(sp.count) % 12
    row = np.arange(sp.count) // 12
    wall = np.flatnonzero(col < 6)
    wall_holes = [int(s) for s in wall if (row[s], col[s]) in ((3, 2), (5, 4))]
    tree_known = np.flatnonzero((col >= 6) & (col < 8) & (row < 2))
    known = [s for s in wall if s not in wall_holes] + list(tree_known)
    samples = samples_in(sp, known, lambda s, x, y: 10.0 if col[s] < 6 else 4.0)
    return img, sp, samples, col, wall_holes


def test_targets_count_distinct_reconstructed_pixels():
    sp = block_superpixels(20, 20, 10)  # 4 superpixels of 100 px
    xy = np.array([[1, 1], [1, 1], [1, 1], [12, 2], [13, 2]], np.float32)  # sp0: 1 distinct px, sp1: 2
    s = ImageSamples(xy=xy, depth=np.ones(5, np.float32), source=np.zeros(5, np.uint8),
                     point_id=np.full(5, -1, np.int64))
    t = target_mask(sp.labels, s, fraction=0.015)
    assert t.tolist() == [True, False, True, True]


def test_tree_targets_get_tree_depth_and_wall_targets_wall_depth():
    img, sp, samples, col, wall_holes = wall_and_tree()
    res, stats = synthesize_image(img, sp, samples, Config())
    flags = res.sp_flags
    targets = np.flatnonzero(flags & SP_TARGET)
    assert stats["targets"] == targets.size == 2 + 6 * 8 - 4
    assert stats["filled_fraction"] == 1.0
    assert np.all(flags[targets] & SP_FILLED)
    synth = res.samples.source == SOURCE_SYNTH
    assert synth.sum() == 12 * targets.size
    assert np.all(res.samples.point_id[synth] == -1)
    px = np.rint(res.samples.xy[synth]).astype(int)
    owner = sp.labels[px[:, 1], px[:, 0]]
    d = res.samples.depth[synth]
    on_tree = col[owner] >= 6
    np.testing.assert_allclose(d[on_tree], 4.0, rtol=0.01)
    np.testing.assert_allclose(d[~on_tree], 10.0, rtol=0.01)
    assert set(owner[~on_tree].tolist()) == set(wall_holes)
    # the reconstructed samples are all still there, first and unchanged
    n0 = samples.depth.size
    np.testing.assert_array_equal(res.samples.depth[:n0], samples.depth)
    assert np.all(np.isfinite(res.samples.depth))


def test_synthesis_is_deterministic_for_a_seed():
    img, sp, samples, _, _ = wall_and_tree()
    a, _ = synthesize_image(img, sp, samples, Config(), seed=(0, 3))
    b, _ = synthesize_image(img, sp, samples, Config(), seed=(0, 3))
    c, _ = synthesize_image(img, sp, samples, Config(), seed=(0, 4))
    np.testing.assert_array_equal(a.samples.xy, b.samples.xy)
    np.testing.assert_array_equal(a.samples.depth, b.samples.depth)
    assert not np.array_equal(a.samples.xy, c.samples.xy)


def test_sources_at_two_split_depths_leave_a_hole():
    """Every source superpixel holds depths 2 and 20 (e.g. tree silhouette over a far wall): no target
    can be trusted, so all become holes, unusable, with no synthesized sample."""
    sp = block_superpixels(40, 40, 10)
    img = np.full((40, 40, 3), 120, np.uint8)
    sources = [0, 1, 2, 3, 4, 7, 8, 11]
    samples = samples_in(sp, sources, lambda s, x, y: 2.0 if int(x) % 2 else 20.0, per_sp=20)
    res, stats = synthesize_image(img, sp, samples, Config())
    targets = np.flatnonzero(res.sp_flags & SP_TARGET)
    assert targets.size == 8
    assert np.all(res.sp_flags[targets] & SP_HOLE)
    assert np.all(res.sp_flags[targets] & SP_UNUSABLE)
    assert stats["holes"] == 8 and stats["filled"] == 0
    assert not np.any(res.samples.source == SOURCE_SYNTH)


def test_iterations_fill_targets_beyond_reach_from_earlier_fills():
    """A strip of alternating colours with depth only at its left end and a path limit of 2.5 (two
    edges): each iteration reaches two superpixels further, using those filled before as sources."""
    sp = block_superpixels(10, 100, 10)  # 1 × 10 superpixels
    img = np.zeros((10, 100, 3), np.uint8)
    for s in range(10):
        img[:, 10 * s:10 * s + 10] = RED if s % 2 == 0 else GREEN
    samples = samples_in(sp, [0, 1], lambda s, x, y: 5.0)
    h = lab_histograms(img, sp.labels, Config().histogram_bins)
    step = chi2_pairs(h[:1], h[1:2])[0]  # χ² between the two colours: the length of every edge
    res, stats = synthesize_image(img, sp, samples, Config(path_limit=2.5 * step))
    assert stats["filled"] == 8
    assert stats["iterations"] >= 4
    synth = res.samples.source == SOURCE_SYNTH
    np.testing.assert_allclose(res.samples.depth[synth], 5.0, rtol=1e-5)


def test_sky_superpixels_get_sky_depth_and_are_not_targets():
    img, sp, samples, col, _ = wall_and_tree()
    sky = np.zeros(sp.labels.shape, bool)
    sky[:20, 60:] = True  # the top two rows of the tree side (half of them hold samples)
    sky[20:25, 60:] = True  # a minority of the next row: not enough to call it sky
    res, stats = synthesize_image(img, sp, samples, Config(), sky_mask=sky, sky_depth=100.0)
    sky_sp = np.flatnonzero(res.sp_flags & SP_SKY)
    assert sorted(sky_sp.tolist()) == [8, 9, 10, 11, 20, 21, 22, 23]  # depthless majority-sky blocks
    assert not np.any(res.sp_flags[sky_sp] & SP_TARGET)
    is_sky = res.samples.source == SOURCE_SKY
    assert is_sky.sum() == 12 * sky_sp.size
    np.testing.assert_allclose(res.samples.depth[is_sky], 100.0)
    assert stats["sky_superpixels"] == 8
    assert res.sky_mask is sky


@pytest.mark.parametrize("case", ["no_samples", "one_superpixel", "single_sample", "nan_sample"])
def test_degenerate_inputs_stay_finite(case):
    sp = block_superpixels(30, 30, 10)
    img = np.full((30, 30, 3), 90, np.uint8)
    if case == "no_samples":
        samples = empty_samples()
    elif case == "one_superpixel":
        sp = block_superpixels(30, 30, 30)
        samples = empty_samples()
    elif case == "single_sample":
        samples = ImageSamples(xy=np.array([[4.0, 4.0]], np.float32), depth=np.array([3.0], np.float32),
                               source=np.zeros(1, np.uint8), point_id=np.zeros(1, np.int64))
    else:
        samples = samples_in(sp, [0, 4], lambda s, x, y: 3.0)
        samples.depth[0] = np.nan
        samples.xy[1] = (-50, 1e9)
    res, stats = synthesize_image(img, sp, samples, Config())
    assert res.sp_flags.shape == (sp.count,)
    assert np.all(np.isfinite(res.samples.depth[res.samples.source == SOURCE_SYNTH]))
    assert all(np.isfinite(v) for v in stats.values())
    if case in ("no_samples", "one_superpixel"):
        assert np.all(res.sp_flags & SP_UNUSABLE)
    if case == "single_sample":
        # 1 px of 100 ≥ 0.5 %: the superpixel with the sample is the only source; everything gets 3 m
        assert stats["filled_fraction"] == 1.0
        np.testing.assert_allclose(res.samples.depth, 3.0, rtol=1e-6)


def test_histogram_test_peaks():
    one = np.full(50, 7.0) * np.exp(np.linspace(-0.02, 0.02, 50))
    ok, p = depth_histogram_test(one, 0.05, 0.1)
    assert ok and np.all(p > 0) and np.all(p <= 1)
    two_touching = np.r_[np.full(30, 7.0), np.full(20, 7.0 * np.exp(0.06))]
    assert depth_histogram_test(two_touching, 0.05, 0.1)[0]
    split = np.r_[np.full(30, 7.0), np.full(20, 14.0)]
    assert not depth_histogram_test(split, 0.05, 0.1)[0]
    with_outlier = np.r_[np.full(40, 7.0), [30.0]]  # one stray sample: below 10 % of the peak
    ok, p = depth_histogram_test(with_outlier, 0.05, 0.1)
    assert ok and p[-1] == pytest.approx(1 / 41)


def test_interpolation_is_finite_on_a_sample_and_exact_for_constant_depth():
    y = np.array([[0.0, 0.0], [10.0, 0.0]])
    x = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    d = interpolate_inverse_depth(x, y, np.array([2.0, 2.0]), np.array([0.5, 0.5]), 0.5)
    np.testing.assert_allclose(d, 2.0)
    d = interpolate_inverse_depth(x, y, np.array([2.0, 8.0]), np.array([0.5, 0.5]), 0.5)
    assert d[0] == pytest.approx(2.0, rel=0.01) and d[2] == pytest.approx(8.0, rel=0.01)
    assert d[1] == pytest.approx(1 / (0.5 / 2 + 0.5 / 8))  # midway: mean of inverse depths


def test_naive_fill_takes_median_of_neighbours():
    img, sp, samples, col, wall_holes = wall_and_tree()
    depth = naive_fill(sp, samples)
    assert np.all(np.isfinite(depth))
    np.testing.assert_allclose(depth[wall_holes], 10.0)
    assert depth[2 * 12 + 7] == pytest.approx(4.0)  # below a known tree block, away from the wall
    # at the silhouette it mixes the wall (10) and the tree (4): the flaw synthesis avoids
    assert depth[2 * 12 + 6] == pytest.approx(7.0)


def test_stages_run_through_the_cached_pipeline(tmp_path):
    """sky → depth_synthesis → correspondences as pipeline stages over hand-built upstream artifacts:
    per-image parts merge into the contracts, stats are filled, a rerun comes from the cache."""
    from proto.cameras import Camera
    from worker.artifacts import Calibration, Correspondences, DepthSamples, Ingested, Superpixels, Synthesis
    from worker.pipeline import Pipeline
    from worker.stages import correspondences, depth_synthesis, sky

    img, sp, samples, _, _ = wall_and_tree()
    K = np.array([[100.0, 0, 59.5], [0, 100.0, 39.5], [0, 0, 1]])
    cams = [Camera(K=K, R=np.eye(3), t=np.array([-x, 0.0, 0.0]), width=120, height=80) for x in (0.0, 0.5)]
    calib = Calibration(cameras=list(cams), points=np.zeros((1, 3)), colors=np.zeros((1, 3), np.uint8),
                        observations=[(np.array([0]), np.array([[5.0, 5.0]])),
                                      (np.array([0]), np.array([[15.0, 5.0]]))])
    inputs = {
        "ingest": Ingested(names=["a.jpg", "b.jpg"], images=[img, img], original_paths=["a", "b"],
                           original_sizes=[(120, 80)] * 2),
        "calibrate": calib,
        "depth_samples": DepthSamples([samples, samples]),
        "superpixels": Superpixels([sp, sp]),
    }
    stages = [m.stage(m.Config()) for m in (sky, depth_synthesis, correspondences)]
    pipe = Pipeline(stages=stages, cache_dir=tmp_path, inputs=inputs)
    out = pipe.run()
    syn: Synthesis = out["depth_synthesis"]
    assert len(syn.images) == 2 and syn.stats["filled_fraction"] == 1.0
    # the depthless tree reaches the top border and nothing moves between the two identical views:
    # the sky stage may take it for sky; either way every depthless superpixel is accounted for
    assert syn.stats["targets"] + syn.stats["sky_superpixels"] == 2 * (2 + 6 * 8 - 4)
    assert syn.stats["time_per_image_median_s"] > 0
    sky_out = out["sky"]
    assert len(sky_out.ran) == 2 and all("top border" in r for r in sky_out.reason)
    assert all((m is not None) == ran for m, ran in zip(sky_out.masks, sky_out.ran, strict=True))
    corr: Correspondences = out["correspondences"]
    assert corr.edges.tolist() == [[0, 0, 1, 1]]
    again = Pipeline(stages=stages, cache_dir=tmp_path, inputs=inputs)
    again.run()
    assert again.cached == {"sky": True, "depth_synthesis": True, "correspondences": True}
