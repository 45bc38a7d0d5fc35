"""calibrate: pycolmap ⇄ proto conventions, known cameras (cameras.json / COLMAP model), failures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from proto.cameras import Camera, load_cameras_json
from worker.artifacts import Ingested
from worker.build import BuildError
from worker.stages import calibrate, ingest

DATASETS = Path(__file__).resolve().parents[2] / ".." / "shared" / "datasets"


def fountain(n: int | None = None) -> Path:
    d = DATASETS / "fountain-P11"
    if not (d / "images").is_dir():
        pytest.skip(f"real datasets not found at {DATASETS.resolve()}")
    return d


def colmap_camera(cam_id: int = 1) -> pycolmap.Camera:
    c = pycolmap.Camera.create_from_model_name(cam_id, "PINHOLE", 0.0, 640, 480)
    c.params = [500.0, 510.0, 320.0, 240.0]
    return c


def test_colmap_pixel_centres_are_shifted_by_half_a_pixel() -> None:
    c = colmap_camera()
    R = pycolmap.Rotation3d(np.array([0.1, -0.2, 0.05]))
    pose = pycolmap.Rigid3d(R, np.array([0.3, -0.1, 2.0]))
    cam = calibrate.camera_from_colmap(c, pose, 640, 480)
    X = np.array([[0.5, -0.3, 4.0], [-1.0, 0.2, 6.0]])
    ours, _ = cam.project(X)
    Xc = (pose.matrix()[:, :3] @ X.T).T + pose.matrix()[:, 3]
    theirs = np.array([c.img_from_cam(x) for x in Xc])
    assert np.allclose(ours, theirs - 0.5, atol=1e-9)


def fake_ingested(names: list[str], w: int, h: int) -> Ingested:
    imgs = [np.zeros((h, w, 3), np.uint8) for _ in names]
    return Ingested(names=names, images=imgs, original_paths=names, original_sizes=[(w, h)] * len(names))


def test_known_cameras_json_is_matched_by_name_and_rescaled(tmp_path: Path) -> None:
    K = [[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]
    doc = {"images": [{"file": "a.jpg", "width": 640, "height": 480, "K": K, "R": np.eye(3).tolist(),
                       "t": [0, 0, 1]}]}
    path = tmp_path / "cameras.json"
    path.write_text(json.dumps(doc))
    cams, warnings = calibrate.load_known_cameras(path, fake_ingested(["a.jpg", "b.jpg"], 320, 240))
    assert cams[1] is None and any("b.jpg" in w for w in warnings)
    assert cams[0] is not None and (cams[0].width, cams[0].height) == (320, 240)
    assert cams[0].K[0, 0] == pytest.approx(250.0) and cams[0].K[0, 2] == pytest.approx(159.5)


def test_known_cameras_from_a_colmap_model_folder(tmp_path: Path) -> None:
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(colmap_camera())
    pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([0.0, 0.1, 0.0])), np.array([1.0, 0.0, 0.5]))
    rec.add_image_with_trivial_frame(pycolmap.Image(name="sub/a.jpg", camera_id=1, image_id=1), pose)
    for fmt in ("text", "binary"):
        folder = tmp_path / fmt
        folder.mkdir()
        (rec.write_text if fmt == "text" else rec.write_binary)(str(folder))
        cams, _ = calibrate.load_known_cameras(folder, fake_ingested(["a.jpg"], 640, 480))
        assert cams[0] is not None
        assert np.allclose(cams[0].K, np.array([[500, 0, 319.5], [0, 510, 239.5], [0, 0, 1]]))
        assert np.allclose(cams[0].R, pose.rotation.matrix()) and np.allclose(cams[0].t, [1, 0, 0.5])


def test_unreadable_known_cameras_fail_clearly(tmp_path: Path) -> None:
    bad = tmp_path / "cameras.json"
    bad.write_text("{")
    with pytest.raises(BuildError, match="not a readable cameras.json"):
        calibrate.load_known_cameras(bad, fake_ingested(["a.jpg"], 64, 64))
    with pytest.raises(BuildError, match="not a readable COLMAP model"):
        calibrate.load_known_cameras(tmp_path, fake_ingested(["a.jpg"], 64, 64))


def test_unrelated_photos_fail_with_a_clear_message(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (240, 320, 3), dtype=np.uint8) for _ in range(3)]
    ing = Ingested(names=["0.png", "1.png", "2.png"], images=images, original_paths=[""] * 3,
                   original_sizes=[(320, 240)] * 3)
    with pytest.raises(BuildError, match="registered|no consistent camera poses"):
        calibrate.run(calibrate.Config(), ing, None, tmp_path)
    assert list((tmp_path / "cache").iterdir()) == []  # the temporary workspace is gone


@pytest.mark.slow
def test_known_cameras_only_triangulate(tmp_path: Path) -> None:
    d = fountain()
    photos = sorted((d / "images").iterdir())[3:8]
    ing = ingest.run(ingest.Config(), photos)
    calib = calibrate.run(calibrate.Config(), ing, d / "cameras.json", tmp_path)
    gt = load_cameras_json(str(d / "cameras.json"))
    assert calib.mode == "known"
    for name, cam in zip(ing.names, calib.cameras, strict=True):
        assert isinstance(cam, Camera)
        assert np.allclose(cam.K, gt[name].K) and np.allclose(cam.R, gt[name].R)
    assert len(calib.points) > 2000 and calib.reprojection_error_px < 1.0
    # the triangulated points project where they were observed, in our pixel convention
    for cam, (idx, xy) in zip(calib.cameras, calib.observations, strict=True):
        assert cam is not None and len(idx) > 500
        uv, _ = cam.project(calib.points[idx])
        assert np.median(np.linalg.norm(uv - xy, axis=1)) < 1.0
