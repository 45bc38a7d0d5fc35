"""The reference (numpy) backend against the analytic images of the synthetic scene."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_scene as ss

from proto.cameras import Camera, InvalidPoseError
from render.engine import RenderConfig, RenderRequest, create_renderer
from render.reference.blend import blend, blend_weights
from render.reference.raster import CameraLayer


def mae(frame_rgb: np.ndarray, cam: Camera) -> tuple[float, np.ndarray]:
    gt, _, _, hit = ss.trace(cam)
    return float(np.abs(frame_rgb / 255.0 - gt)[hit].mean()), hit


@pytest.mark.parametrize(
    "position",
    [(0.15, 0.0, 0.0), (-0.4, 0.1, 0.3), (0.25, -0.1, 0.8), (0.5, 0.05, 0.3)],
)
def test_novel_views_match_the_analytic_image(reference_renderer, position):
    cam = ss.novel_camera(position)
    frame = reference_renderer.render(RenderRequest(camera=cam))
    err, _ = mae(frame.rgb, cam)
    assert err < 0.006, err  # ~1.5/255 mean absolute error, occlusion edge included
    assert frame.rgb.shape == (cam.height, cam.width, 3) and frame.rgb.dtype == np.uint8
    s = frame.stats
    assert s["backend"] == "reference" and s["mode"] == "ours"
    assert len(s["cameras_used"]) == 4 and s["n_triangles"] > 0
    assert {"select", "warp", "blend", "holes", "total"} <= set(s["timings_ms"])


def test_the_foreground_panel_occludes_the_facade_at_the_right_place(reference_renderer):
    import cv2

    cam = ss.novel_camera((0.45, 0.0, 0.5), target=(0.0, 0.0, 6.0))
    frame = reference_renderer.render(RenderRequest(camera=cam))
    gt, _, fg, _ = ss.trace(cam)
    err = np.abs(frame.rgb / 255.0 - gt).max(axis=2)
    # away from the 1-px silhouette, both the panel and the façade around it are right (a panel drawn at
    # the wrong place or a depth test gone wrong would give errors of ~0.5 over whole regions)
    ring = cv2.dilate(fg.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool) & ~fg
    inner = cv2.erode(fg.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    outer = ring & ~cv2.dilate(fg.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert np.mean(err[inner] < 0.03) > 0.99
    assert np.mean(err[outer] < 0.03) > 0.99


def test_at_an_input_camera_the_photo_is_reproduced(reference_renderer, scene_package):
    im = scene_package.images[1]
    frame = reference_renderer.render(RenderRequest(camera=im.camera))
    assert np.abs(frame.rgb.astype(int) - im.photo.astype(int)).mean() < 1.0  # in 0..255
    assert frame.stats["cameras_used"][0] == 1
    assert frame.stats["hole_fraction"] == 0.0 and frame.stats["holes_ran"] is False


def test_leave_one_out_does_not_use_the_excluded_photo(reference_renderer, scene_package):
    im = scene_package.images[2]
    frame = reference_renderer.render(RenderRequest(camera=im.camera, exclude=frozenset({2})))
    assert 2 not in frame.stats["cameras_used"]
    err, _ = mae(frame.rgb, im.camera)
    assert err < 0.008, err  # still a good image from the neighbours


def test_holes_are_filled_only_when_present(reference_renderer):
    inside = reference_renderer.render(RenderRequest(camera=ss.novel_camera((0.1, 0.0, 0.5))))
    assert inside.stats["holes_ran"] is False and inside.stats["hole_fraction"] == 0.0
    back = reference_renderer.render(RenderRequest(camera=ss.novel_camera((0.0, 0.0, -1.5))))
    # stepping back sees past the photos' borders: holes, filled smoothly (no black)
    assert back.stats["holes_ran"] is True and 0.1 < back.stats["hole_fraction"] < 0.6
    assert back.rgb.reshape(-1, 3).sum(1).min() > 0


def test_superpixels_behind_the_camera_are_dropped(reference_renderer):
    # between the panel (z = 4) and the façade (z = 6): the panel is behind the camera
    cam = ss.novel_camera((0.0, 0.0, 4.5), target=(0.0, 0.0, 6.0))
    frame = reference_renderer.render(RenderRequest(camera=cam))
    red = (frame.rgb[:, :, 0] > 180) & (frame.rgb[:, :, 1] < 110)
    assert red.mean() < 0.01
    assert np.all(np.isfinite(frame.rgb))


def test_nosynth_draws_fewer_superpixels_and_leaves_holes_with_one_camera(scene_package):
    single = type(scene_package)(
        root="",
        manifest={},
        images=scene_package.images[2:3],
        correspondences=scene_package.correspondences,
        points=scene_package.points,
    )
    r = create_renderer(single, backend="reference")
    cam = single.images[0].camera
    ours = r.render(RenderRequest(camera=cam, mode="ours"))
    nosynth = r.render(RenderRequest(camera=cam, mode="ours-nosynth"))
    assert nosynth.stats["n_triangles"] < ours.stats["n_triangles"]
    assert ours.stats["hole_fraction"] == 0.0 and nosynth.stats["hole_fraction"] > 0.05


def test_invalid_poses_raise_and_unknown_modes_give_a_black_frame(reference_renderer):
    good = ss.novel_camera((0.1, 0.0, 0.0))
    bad_t = Camera(K=good.K, R=good.R, t=np.array([np.nan, 0, 0]), width=160, height=120)
    with pytest.raises(InvalidPoseError):
        reference_renderer.render(RenderRequest(camera=bad_t))
    with pytest.raises(InvalidPoseError, match="size"):
        reference_renderer.render(
            RenderRequest(camera=Camera(K=good.K, R=good.R, t=good.t, width=9000, height=10))
        )
    with pytest.raises(InvalidPoseError, match="rotation"):
        reference_renderer.render(
            RenderRequest(camera=Camera(K=good.K, R=2 * good.R, t=good.t, width=16, height=9))
        )
    f = reference_renderer.render(RenderRequest(camera=good, mode="no-such-mode"))
    assert "unknown mode" in f.stats["error"] and f.rgb.shape == (120, 160, 3) and not f.rgb.any()


def test_blend_weights_follow_the_ulr_rule_and_the_heuristics():
    cfg = RenderConfig()
    pen = np.array([[[0.1, 0.2, 0.4, np.inf]]])
    depth = np.array([[[5.0, 6.0, 5.0, 0.0]]])
    no = np.zeros((1, 1, 4), bool)
    idx, w = blend_weights(pen, depth, no, no | True, cfg)
    assert idx[0, 0].tolist() == [0, 1]
    w1, w2 = (1 - 0.1 / 0.4) / (0.1 + 1e-3), (1 - 0.2 / 0.4) / (0.2 + 1e-3)
    np.testing.assert_allclose(w[0, 0], [w1 / (w1 + w2), w2 / (w1 + w2)])
    # the best is synthesized without correspondence, the second is not synthesized: second × 1.5
    synth = np.array([[[True, False, False, False]]])
    _, ws = blend_weights(pen, depth, synth, no, cfg)
    np.testing.assert_allclose(ws[0, 0, 1] / ws[0, 0, 0], 1.5 * w2 / w1)
    # both synthesized: the farther (second, z = 6) × 1.5
    both = np.array([[[True, True, False, False]]])
    _, wb = blend_weights(pen, depth, both, no | True, cfg)
    np.testing.assert_allclose(wb[0, 0, 1] / wb[0, 0, 0], 1.5 * w2 / w1)
    # the second equal to the third: weight 0 (no pop when they swap)
    _, wt = blend_weights(np.array([[[0.1, 0.3, 0.3, 0.5]]]), depth, no, no, cfg)
    np.testing.assert_allclose(wt[0, 0], [1.0, 0.0])


def test_never_more_than_two_images_per_pixel():
    cam = ss.novel_camera((0.0, 0.0, 0.0), width=8, height=6)
    cols = [(1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0), (1.0, 1.0, 1.0)]
    layers = [
        CameraLayer(
            color=np.broadcast_to(np.array(c, np.float32), (6, 8, 3)).copy(),
            code=np.ones((6, 8), np.uint8),
            depth=np.full((6, 8), 5.0, np.float32),
        )
        for c in cols
    ]
    centers = [np.array([x, 0.0, 0.0]) for x in (0.1, -0.1, 0.2, -0.2)]
    out, known = blend(layers, centers, cam, RenderConfig())
    assert known.all()
    # only the two nearest (red at +0.1 and green at -0.1) contribute: blue stays 0 everywhere
    assert np.all(out[:, :, 2] < 1e-6) and np.all(out[:, :, 0] > 0.2) and np.all(out[:, :, 1] > 0.2)


@pytest.mark.parametrize("backend", ["reference", "gl"])
def test_degenerate_packages_give_finite_frames(scene_package, backend):
    import dataclasses

    from proto.package import SP_UNUSABLE, Package

    cam = ss.novel_camera((0.1, 0.0, 0.2))
    empty = Package(
        root="",
        manifest={},
        images=[],
        correspondences=np.zeros((0, 4), np.int32),
        points=np.zeros((0, 3), np.float32),
    )
    im = scene_package.images[2]
    S = im.n_superpixels
    unusable = dataclasses.replace(im, sp_flags=np.full(S, SP_UNUSABLE, np.uint8))
    # operators that blow up (1e30 gains): every vertex far out of range → superpixels dropped, not drawn
    exploding = dataclasses.replace(im, operators=(im.operators * np.complex64(1e30)).astype(np.complex64))
    for images in ([], [unusable], [exploding], [unusable, im]):
        pkg = (
            empty
            if not images
            else Package(
                root="",
                manifest={},
                images=images,
                correspondences=empty.correspondences,
                points=empty.points,
            )
        )
        r = create_renderer(pkg, backend=backend)
        f = r.render(RenderRequest(camera=cam))
        r.close()
        assert "error" not in f.stats, f.stats.get("error")
        assert f.rgb.shape == (120, 160, 3) and np.isfinite(f.stats["hole_fraction"])
        if len(images) < 2:
            assert f.stats["n_triangles"] == 0 and not f.rgb.any()
        else:
            assert f.stats["hole_fraction"] < 0.01  # the good image alone covers the view (but disocclusions)


def test_blend_weights_are_a_partition_of_unity_over_at_most_two_images():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    finite_or_inf = st.one_of(st.floats(0.0, 3.2), st.just(np.inf))

    @settings(max_examples=300, deadline=None)
    @given(
        st.lists(finite_or_inf, min_size=1, max_size=4),
        st.lists(st.booleans(), min_size=8, max_size=8),
        st.lists(st.floats(0.1, 100.0), min_size=4, max_size=4),
    )
    def check(pens, flags, depths):
        k = len(pens)
        pen = np.array(pens, float).reshape(1, 1, k)
        synth = np.array(flags[:k]).reshape(1, 1, k)
        corr = np.array(flags[4 : 4 + k]).reshape(1, 1, k)
        depth = np.array(depths[:k]).reshape(1, 1, k)
        idx, w = blend_weights(pen, depth, synth, corr, RenderConfig())
        assert np.all(np.isfinite(w)) and np.all(w >= 0)
        n_finite = int(np.isfinite(pen).sum())
        if n_finite == 0:
            assert w.sum() == 0
            return
        assert w.sum() == pytest.approx(1.0)
        assert np.isfinite(pen[0, 0, idx[0, 0, 0]])  # the first chosen is a covering image
        if n_finite == 1:
            assert w[0, 0, 1] == 0.0
        order = np.sort(pen[0, 0])
        if n_finite >= 3 and order[1] == order[2] and order[0] < order[1]:
            assert w[0, 0, 1] == 0.0  # the second ties the third: faded out, no pop when they swap

    check()
