"""Sky detection: runs only where depthless superpixels touch the top border, and finds the sky there."""

from __future__ import annotations

import numpy as np
from superpixel_scenes import block_superpixels, samples_in

from worker.artifacts import SOURCE_SKY, SP_SKY
from worker.stages.depth_synthesis import Config as SynthConfig
from worker.stages.depth_synthesis import synthesize_image
from worker.stages.sky import Config, detect_sky

SKY_BLUE = (120, 170, 230)
FACADE = (150, 110, 80)


def street(with_sky: bool):
    """90×120 image, 10-px blocks (9 rows × 12 cols). With sky: the top 3 block rows are sky except a
    façade column (cols 0–2) reaching the top; a blue window on the façade (depthless, not sky)."""
    sp = block_superpixels(90, 120, 10)
    rng = np.random.default_rng(3)
    img = np.empty((90, 120, 3), np.uint8)
    img[:] = FACADE
    row = np.arange(sp.count) // 12
    col = np.arange(sp.count) % 12
    truth = np.zeros((90, 120), bool)
    if with_sky:
        truth[:30, 30:] = True
    img[truth] = SKY_BLUE
    img[60:70, 90:100] = SKY_BLUE  # window: sky-coloured, depthless, not touching the top
    img = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    window = 6 * 12 + 9
    known = [int(s) for s in range(sp.count)
             if not (with_sky and row[s] < 3 and col[s] >= 3) and s != window]
    samples = samples_in(sp, known, lambda s, x, y: 8.0 + 0.01 * x, per_sp=5)
    return img, sp, samples, truth


def test_sky_found_where_depthless_superpixels_touch_the_top():
    img, sp, samples, truth = street(with_sky=True)
    res = detect_sky(img, sp, samples, Config())
    assert res.ran, res.reason
    assert res.mask is not None and res.mask.shape == truth.shape
    assert res.mask[truth].mean() >= 0.9
    assert res.mask[~truth].mean() <= 0.02
    assert not res.mask[60:70, 90:100].any()  # the blue window stays non-sky
    assert 8.0 < res.sky_depth <= 8.0 + 0.01 * 120


def test_full_resolution_cut_agrees_with_reduced():
    img, sp, samples, truth = street(with_sky=True)
    res = detect_sky(img, sp, samples, Config(work_width=10_000))
    assert res.ran and res.mask is not None
    assert res.mask[truth].mean() >= 0.95 and res.mask[~truth].mean() <= 0.01


def test_no_sky_stage_when_the_top_border_is_reconstructed():
    img, sp, samples, _ = street(with_sky=False)
    res = detect_sky(img, sp, samples, Config())
    assert not res.ran
    assert res.mask is None
    assert res.reason == "no depthless superpixel touches the top border"


def test_a_sliver_of_depthless_top_border_is_not_sky():
    img, sp, samples, _ = street(with_sky=False)
    keep = ~((samples.xy[:, 1] < 10) & (samples.xy[:, 0] >= 110))  # one top block loses its samples
    samples.xy, samples.depth = samples.xy[keep], samples.depth[keep]
    samples.source, samples.point_id = samples.source[keep], samples.point_id[keep]
    res = detect_sky(img, sp, samples, Config(min_top_border_fraction=0.1))
    assert not res.ran and "8.3 % of the top border" in res.reason


def test_unregistered_image_says_why():
    img, sp, samples, _ = street(with_sky=True)
    none = samples_in(sp, [], lambda s, x, y: 1.0)
    res = detect_sky(img, sp, none, Config())
    assert not res.ran and "no depth samples" in res.reason


def test_synthesis_puts_sky_behind_the_scene():
    img, sp, samples, truth = street(with_sky=True)
    res = detect_sky(img, sp, samples, Config())
    syn, stats = synthesize_image(img, sp, samples, SynthConfig(), sky_mask=res.mask, sky_depth=res.sky_depth)
    sky_sp = np.flatnonzero(syn.sp_flags & SP_SKY)
    assert sky_sp.size == 27  # 3 rows × 9 columns of blocks
    d = syn.samples.depth[syn.samples.source == SOURCE_SKY]
    assert d.size == 12 * 27 and np.all(d == np.float32(res.sky_depth))


def _camera(x: float):
    from proto.cameras import Camera

    K = np.array([[100.0, 0, 59.5], [0, 100.0, 44.5], [0, 0, 1]])
    return Camera(K=K, R=np.eye(3), t=np.array([-x, 0.0, 0.0]), width=120, height=90)


def test_sky_at_infinity_is_kept_across_an_exposure_change():
    """A neighbour translated sideways sees the sky unmoved (a little brighter); the check keeps it."""
    img, sp, samples, truth = street(with_sky=True)
    other = np.clip(img.astype(np.float32) * 1.1, 0, 255).astype(np.uint8)
    other[30:] = np.roll(img[30:], 12, axis=1)  # the near scene moves with parallax
    res = detect_sky(img, sp, samples, Config(), camera=_camera(0.0), neighbours=[(other, _camera(1.0))])
    assert res.ran and "at infinity" in res.reason
    assert res.mask[truth].mean() >= 0.9


def test_a_blank_wall_that_moves_with_parallax_is_not_sky():
    """Same layout, but the depthless region at the top is a textured wall that shifts 12 px in the
    neighbour: it is not at infinity, so the stage does not run and says why."""
    img, sp, samples, truth = street(with_sky=True)
    rng = np.random.default_rng(5)
    wall = rng.integers(150, 230, size=(30, 120, 1)).astype(np.uint8).repeat(3, axis=2)
    img[:30] = np.where(truth[:30, :, None], wall, img[:30])
    other = np.roll(img, 12, axis=1)
    res = detect_sky(img, sp, samples, Config(), camera=_camera(0.0), neighbours=[(other, _camera(1.0))])
    assert not res.ran and res.mask is None
    assert "not at infinity" in res.reason


def test_second_pass_takes_sky_inside_superpixels_that_straddle_the_skyline():
    """The skyline at y = 25 cuts through a row of 10-px superpixels that hold samples on the façade
    side: the first cut cannot take their sky part, the second (after the check confirms sky) does."""
    img, sp, samples, _ = street(with_sky=True)
    truth = np.zeros(sp.labels.shape, bool)
    truth[:25, 30:] = True
    blue, facade = np.array(SKY_BLUE, np.uint8), np.array(FACADE, np.uint8)
    img[20:30, 30:] = np.where(truth[20:30, 30:, None], blue, facade)
    row = np.arange(sp.count) // 12
    col = np.arange(sp.count) % 12
    mixed = [int(s) for s in range(sp.count) if row[s] == 2 and col[s] >= 3]
    extra = samples_in(sp, mixed, lambda s, x, y: 8.0, per_sp=100)
    keep = extra.xy[:, 1] >= 26  # samples on the façade side only (the texture ends a pixel short)
    for f in ("xy", "depth", "source", "point_id"):
        setattr(samples, f, np.concatenate([getattr(samples, f), getattr(extra, f)[keep]]))
    cams = (_camera(0.0), _camera(1.0))
    first_only = detect_sky(img, sp, samples, Config(second_pass=False), camera=cams[0],
                            neighbours=[(img, cams[1])])
    both = detect_sky(img, sp, samples, Config(), camera=cams[0], neighbours=[(img, cams[1])])
    assert first_only.ran and both.ran
    assert first_only.mask[20:25, 30:].mean() < 0.1
    assert both.mask[20:25, 30:].mean() > 0.8
    assert both.mask[~truth].mean() < 0.01
