"""Baseline render modes (ulr, videomesh, nearest) on an analytic façade scene with exact ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from planar_scene import camera_at, make_package, package_image, render_truth

from evaluation.metrics import score_image
from proto.cameras import Camera
from render.baselines.nearest import fit_plane
from render.baselines.raster import rasterize
from render.baselines.ulr import ulr_weights
from render.baselines.videomesh import build_sample_mesh
from render.engine import RenderRequest, create_renderer

BASELINES = ("ulr", "videomesh", "nearest")


@pytest.fixture(scope="module")
def renderer():
    return create_renderer(make_package(), backend="reference")


@pytest.mark.parametrize("mode", BASELINES)
def test_baseline_reproduces_a_held_out_view_of_a_plane(renderer, mode):
    cam = camera_at(0.25)
    truth, _ = render_truth(cam)
    frame = renderer.render(RenderRequest(camera=cam, mode=mode, exclude=frozenset({2})))
    assert "error" not in frame.stats
    assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8
    scores = score_image(frame.rgb, truth, frame.stats["covered"])
    assert scores.coverage > 0.9
    assert scores.psnr_covered > 35.0
    assert 2 not in frame.stats["cameras_used"]
    assert frame.stats["implementation"] == "reference"


@pytest.mark.parametrize("mode", BASELINES)
def test_baseline_with_every_photo_excluded_is_black_not_an_error(renderer, mode):
    cam = camera_at(0.0)
    frame = renderer.render(RenderRequest(camera=cam, mode=mode, exclude=frozenset(range(5))))
    assert "error" not in frame.stats
    assert frame.rgb.max() == 0
    assert frame.stats["hole_fraction"] == 1.0


@pytest.mark.parametrize("mode", BASELINES)
def test_baseline_looking_away_from_the_scene_stays_finite(renderer, mode):
    cam = camera_at(0.0, yaw=np.pi)  # looks along −z, away from the façade
    frame = renderer.render(RenderRequest(camera=cam, mode=mode))
    assert "error" not in frame.stats
    assert frame.stats["covered"].mean() < 0.05


def test_ulr_without_a_proxy_mesh_says_to_rebuild():
    r = create_renderer(make_package(with_proxy=False), backend="reference")
    frame = r.render(RenderRequest(camera=camera_at(0.0), mode="ulr"))
    assert "proxy_mesh" in frame.stats["error"]
    assert frame.rgb.max() == 0


def test_ulr_weights_are_normalised_over_the_k_best():
    rng = np.random.default_rng(1)
    pen = rng.uniform(0.01, 1.0, (6, 200))
    pen[5, :50] = np.inf  # camera 5 cannot see the first 50 pixels
    w = ulr_weights(pen, k=3)
    np.testing.assert_allclose(w.sum(0), 1.0, atol=1e-9)
    assert ((w > 0).sum(0) <= 3).all()
    assert (w[5, :50] == 0).all()
    best = np.argmin(pen, axis=0)
    assert (np.argmax(w, axis=0) == best).all()


def test_ulr_weights_with_a_single_camera_give_it_everything():
    w = ulr_weights(np.array([[0.3, np.inf]]), k=4)
    assert w[0, 0] == pytest.approx(1.0) and w[0, 1] == 0.0


def test_fit_plane_ignores_outliers():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-3, 3, (400, 2))
    pts = np.column_stack([xy, 5.0 + 0.1 * xy[:, 0]])
    pts[:60] += rng.uniform(-2, 2, (60, 3))  # 15 % outliers
    plane = fit_plane(pts, scale=5.0)
    assert plane is not None
    expected = np.array([-0.1, 0.0, 1.0]) / np.linalg.norm([-0.1, 0.0, 1.0])
    assert abs(abs(plane.normal @ expected) - 1.0) < 1e-4


def test_fit_plane_of_collinear_points_is_none():
    t = np.linspace(0, 1, 20)
    assert fit_plane(np.column_stack([t, 2 * t, 3 * t]), scale=1.0) is None


def test_rasterize_keeps_the_nearest_triangle():
    xy = np.array([[0, 0], [9, 0], [0, 9]] * 2, float)
    z = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    r = rasterize(xy, z, np.array([[0, 1, 2], [3, 4, 5]]), 10, 10)
    assert r.face[1, 1] == 1 and r.depth[1, 1] == pytest.approx(1.0)
    assert r.face[9, 9] == -1 and np.isinf(r.depth[9, 9])


def test_rasterize_drops_triangles_behind_the_camera():
    r = rasterize(
        np.array([[0, 0], [9, 0], [0, 9]], float), np.array([1.0, -1.0, 1.0]), np.array([[0, 1, 2]]), 10, 10
    )
    assert not r.covered.any()


def test_videomesh_drops_triangles_across_a_depth_discontinuity():
    im = package_image("0000.png", camera_at(0.0))
    # left half of the samples 2 m closer: a depth edge at x = 32
    im.sample_depth = np.where(im.sample_xy[:, 0] < 32, 3.0, 5.0).astype(np.float32)
    mesh = build_sample_mesh(im)
    assert len(mesh.faces) > 100
    cam = Camera(K=im.camera.K, R=im.camera.R, t=im.camera.t, width=64, height=48)
    z = cam.world_to_camera(mesh.vertices)[:, 2][mesh.faces]
    assert ((z.max(1) - z.min(1)) < 1e-3).all()


def test_baseline_holes_are_filled_like_ours_and_reported(renderer):
    cam = camera_at(0.25)
    frame = renderer.render(RenderRequest(camera=cam, mode="videomesh", exclude=frozenset({2})))
    holes = ~frame.stats["covered"]
    assert holes.any() and frame.stats["holes_ran"]
    assert frame.stats["hole_fraction"] == pytest.approx(holes.mean())
    assert frame.rgb[holes].max() > 0  # filled, not left black


def test_nearest_homography_agrees_with_per_pixel_ray_casting():
    from render.baselines.common import pixel_grid, sample_photo
    from render.baselines.nearest import image_plane, project_through_plane, warp_through_plane

    pk = make_package()
    src = pk.images[1]
    novel = camera_at(0.3, yaw=0.2)
    plane = image_plane(src)
    col_h, valid_h = warp_through_plane(src.photo, novel, src.camera, plane)
    uv = project_through_plane(novel, src.camera, plane, pixel_grid(novel.width, novel.height))
    col_r, valid_r = sample_photo(src.photo, uv)
    assert (valid_h != valid_r).mean() < 0.01
    both = valid_h & valid_r
    assert np.abs(col_h[both] - col_r[both]).max() < 2.5 / 255


def test_gl_nearest_agrees_with_the_reference():
    from render.gl.context import GLUnavailableError

    pk = make_package()
    try:
        gl = create_renderer(pk, backend="gl")
    except GLUnavailableError as e:
        pytest.skip(f"no GL context: {e}")
    ref = create_renderer(pk, backend="reference")
    for cam in (camera_at(0.25), camera_at(-0.4, yaw=0.3)):
        req = RenderRequest(camera=cam, mode="nearest", exclude=frozenset({2}))
        a, b = gl.render(req), ref.render(req)
        assert "error" not in a.stats and a.stats["implementation"] == "gl"
        assert a.stats["cameras_used"] == b.stats["cameras_used"]
        assert (a.stats["covered"] != b.stats["covered"]).mean() < 0.01
        both = a.stats["covered"] & b.stats["covered"]
        diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int))[both]
        assert diff.mean() < 1.0 and np.percentile(diff, 99) <= 3
