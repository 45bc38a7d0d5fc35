"""proxy_mesh stage: Poisson proxy of the reconstructed points for the ULR baseline."""

from __future__ import annotations

import numpy as np

from proto.cameras import Camera
from worker.artifacts import SOURCE_MVS, Calibration, DepthSamples, ImageSamples
from worker.stages import proxy_mesh


def _camera(x: float) -> Camera:
    K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])
    return Camera(K=K, R=np.eye(3), t=-np.array([x, 0.0, 0.0]), width=80, height=60)


def _wall_scene(n_cams: int = 3, step: int = 4) -> tuple[Calibration, DepthSamples]:
    """A wall at z = 4 seen by cameras along x; every `step`-th pixel is a sample."""
    cams = [_camera(x) for x in np.linspace(-0.5, 0.5, n_cams)]
    ys, xs = np.mgrid[0:60:step, 0:80:step]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float32)
    imgs = [
        ImageSamples(
            xy=xy,
            depth=np.full(len(xy), 4.0, np.float32),
            source=np.full(len(xy), SOURCE_MVS, np.uint8),
            point_id=np.full(len(xy), -1),
        )
        for _ in cams
    ]
    calib = Calibration(
        cameras=list(cams),
        points=np.zeros((0, 3)),
        colors=np.zeros((0, 3), np.uint8),
        observations=[(np.zeros(0, np.int64), np.zeros((0, 2))) for _ in cams],
    )
    return calib, DepthSamples(images=imgs)


def test_normals_face_the_cameras():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500), np.full(500, 4.0)])
    normals = proxy_mesh.estimate_normals(pts, np.zeros_like(pts), knn=12)
    np.testing.assert_allclose(normals[:, 2], -1.0, atol=1e-6)


def test_poisson_proxy_lies_on_the_wall():
    calib, samples = _wall_scene()
    out = proxy_mesh.run(proxy_mesh.Config(depth=5, trim=5.0), calib, samples)
    assert out.method == "poisson"
    V, F = out.vertices, out.faces
    assert V.dtype == np.float32 and F.dtype == np.int32 and len(F) > 50
    assert F.min() >= 0 and F.max() < len(V)
    # the surface stays on the wall where the data is (faces far from the points are dropped)
    centroids = V[F].mean(1)
    assert np.median(np.abs(centroids[:, 2] - 4.0)) < 0.05


def test_too_few_points_fall_back_to_depth_meshes():
    calib, samples = _wall_scene(n_cams=1, step=20)
    out = proxy_mesh.run(proxy_mesh.Config(min_points=1000), calib, samples)
    assert out.method == "depth_meshes"
    assert len(out.faces) > 0
    np.testing.assert_allclose(out.vertices[:, 2], 4.0, atol=1e-5)


def test_no_registered_camera_gives_an_empty_proxy():
    calib, samples = _wall_scene(n_cams=1)
    calib.cameras = [None]
    out = proxy_mesh.run(proxy_mesh.Config(), calib, samples)
    assert out.method == "empty" and out.faces.shape == (0, 3)


def test_ply_round_trip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(10, 3))
    proxy_mesh.write_ply(tmp_path / "p.ply", pts, pts)
    V, F = proxy_mesh.read_ply_mesh(tmp_path / "p.ply")
    np.testing.assert_allclose(V, pts, atol=1e-6)
    assert F.shape == (0, 3)
