"""The GL backend (moderngl, shared standalone EGL context): correct images, shared context, threads."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import synthetic_scene as ss

from proto.cameras import Camera, InvalidPoseError
from render.engine import RenderRequest, create_renderer
from render.gl.context import get_context, gl_lock


@pytest.mark.parametrize("position", [(0.15, 0.0, 0.0), (-0.4, 0.1, 0.3), (0.25, -0.1, 0.8)])
def test_novel_views_match_the_analytic_image(gl_renderer, position):
    cam = ss.novel_camera(position)
    frame = gl_renderer.render(RenderRequest(camera=cam))
    gt, _, _, hit = ss.trace(cam)
    err = float(np.abs(frame.rgb / 255.0 - gt)[hit].mean())
    assert err < 0.006, err
    assert frame.stats["backend"] == "gl" and "error" not in frame.stats
    assert {"select", "warp", "blend", "holes", "total"} <= set(frame.stats["timings_ms"])


def test_hole_filling_runs_only_with_holes(gl_renderer):
    inside = gl_renderer.render(RenderRequest(camera=ss.novel_camera((0.1, 0.0, 0.5))))
    assert inside.stats["holes_ran"] is False and inside.stats["hole_fraction"] == 0.0
    back = gl_renderer.render(RenderRequest(camera=ss.novel_camera((0.0, 0.0, -1.5))))
    assert back.stats["holes_ran"] is True and 0.1 < back.stats["hole_fraction"] < 0.6
    assert back.rgb.reshape(-1, 3).sum(1).min() > 0  # filled, not black


def test_no_camera_at_all_gives_a_black_frame_not_stale_pixels(gl_renderer, scene_package):
    cam = ss.novel_camera((0.1, 0.0, 0.0))
    gl_renderer.render(RenderRequest(camera=cam))  # leaves an image in the targets
    none = gl_renderer.render(RenderRequest(camera=cam, exclude=frozenset(range(len(scene_package.images)))))
    assert none.stats["hole_fraction"] == 1.0 and not none.rgb.any()


def test_output_sizes_can_change_between_frames(gl_renderer):
    for w, h in ((64, 48), (161, 99), (320, 240), (64, 48)):
        cam = ss.novel_camera((0.2, 0.0, 0.2), width=w, height=h)
        f = gl_renderer.render(RenderRequest(camera=cam))
        assert f.rgb.shape == (h, w, 3) and "error" not in f.stats


def test_renderers_share_one_context_and_threads_get_the_same_frames(scene_package, gl_renderer):
    other = create_renderer(scene_package, backend="gl")
    try:
        assert other.state.gl.ctx is gl_renderer.state.gl.ctx is get_context()
        cams = [ss.novel_camera((x, 0.0, 0.3)) for x in (-0.3, -0.1, 0.1, 0.3)]
        expected = [gl_renderer.render(RenderRequest(camera=c)).rgb for c in cams]
        got: dict[int, list[np.ndarray]] = {}

        def work(t: int) -> None:
            r = gl_renderer if t % 2 else other
            got[t] = [r.render(RenderRequest(camera=c)).rgb for c in cams]

        threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for t in range(4):
            for a, b in zip(got[t], expected, strict=True):
                np.testing.assert_array_equal(a, b)
    finally:
        other.close()


def test_invalid_pose_raises_and_the_lock_is_released(gl_renderer):
    good = ss.novel_camera((0.1, 0.0, 0.0))
    K = good.K.copy()
    K[0, 0] = np.inf
    with pytest.raises(InvalidPoseError):
        gl_renderer.render(RenderRequest(camera=Camera(K=K, R=good.R, t=good.t, width=16, height=9)))
    acquired: list[bool] = []

    def take() -> None:
        with gl_lock() as ctx:
            acquired.append(ctx is not None)

    th = threading.Thread(target=take)
    th.start()
    th.join(timeout=10)
    assert acquired == [True]  # another thread can take the GL lock after the refused pose


def test_the_32_bit_matte_texture_gives_the_same_frames(scene_package, gl_renderer, monkeypatch):
    """Packages with superpixel ids above 32767 get an RGBA32I matte instead of RGBA16I: same images."""
    import render.gl.resources as res

    cams = [ss.novel_camera(p) for p in ((0.15, 0.0, 0.0), (0.0, 0.0, -1.5))]
    expected = [gl_renderer.render(RenderRequest(camera=c)).rgb for c in cams]
    monkeypatch.setattr(res, "MATTE_16BIT_MAX_ID", -1)
    wide = create_renderer(scene_package, backend="gl")
    try:
        assert wide.state.gl.image_textures(0).matte.dtype == "i4"
        assert gl_renderer.state.gl.image_textures(0).matte.dtype == "i2"
        for c, e in zip(cams, expected, strict=True):
            assert np.array_equal(wide.render(RenderRequest(camera=c)).rgb, e)
    finally:
        wide.close()
