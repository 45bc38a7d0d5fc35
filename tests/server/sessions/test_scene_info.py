"""SceneInfo of a loaded package, the known answer: every input camera as the minimap draws it, the start
pose, the bounds of the points and cameras (outliers and non-finite points left out), the up vector."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from proto.cameras import Camera
from proto.package import Package
from server.core.config import Settings
from server.sessions.protocol import scene_info
from server.sessions.service import LoadedScene
from tests.render.synthetic_scene import make_package


def _scene(package: Package) -> LoadedScene:
    return LoadedScene("0123456789abcdef", package, renderer=None, nbytes=0, modes=["ours", "nearest"])


@pytest.fixture(scope="module")
def package() -> Package:
    return make_package()  # five cameras at x = -0.6 … 0.6, z = 0, looking along +z; 160×120


def _settings(tmp_path: Path) -> Settings:
    return Settings(storage=tmp_path, max_width=1280, max_height=720)


def test_every_input_camera_is_listed_as_the_minimap_draws_it(package: Package, tmp_path: Path) -> None:
    info = scene_info("0123456789abcdef", _scene(package), 96, 72, 0.9, "nearest", _settings(tmp_path))
    assert info.dataset_id == "0123456789abcdef" and len(info.cameras) == 5
    for i, (cam, im) in enumerate(zip(info.cameras, package.images, strict=True)):
        assert (cam.index, cam.name, cam.width, cam.height) == (i, im.name, 160, 120)
        assert np.allclose(cam.position, im.camera.center) and np.allclose(cam.quaternion, im.camera.quat_c2w)
        assert cam.fov_y == pytest.approx(2 * math.atan(60 / im.camera.K[1, 1]))
    assert [round(c.position[0], 6) for c in info.cameras] == [-0.6, -0.3, 0.0, 0.3, 0.6]
    assert (info.width, info.height, info.fov_y, info.mode) == (96, 72, 0.9, "nearest")
    assert info.modes == ["ours", "nearest"] and (info.max_width, info.max_height) == (1280, 720)


def test_the_start_pose_is_the_middle_input_camera(package: Package, tmp_path: Path) -> None:
    four = replace(package, images=package.images[1:])  # x = -0.3, 0, 0.3, 0.6: index 2 is x = 0.3
    info = scene_info("0123456789abcdef", _scene(four), 64, 48, 1.0, "ours", _settings(tmp_path))
    middle = four.images[2].camera
    assert info.initial_pose.seq == 0 and info.initial_pose.client_time_ms == 0.0
    assert np.allclose(info.initial_pose.position, middle.center) and info.initial_pose.position[0] == 0.3
    assert np.allclose(info.initial_pose.quaternion, middle.quat_c2w)


def test_few_points_bound_the_scene_by_their_extremes(package: Package, tmp_path: Path) -> None:
    points = np.array([[0, 0, 5], [1, -2, 9], [np.nan, 0, 0], [-3, 1, np.inf]], np.float32)
    info = scene_info("0123456789abcdef", _scene(replace(package, points=points)), 64, 48, 1.0, "ours",
                      _settings(tmp_path))  # fmt: skip
    # 2 finite points + 5 camera centres (x -0.6 … 0.6, y 0, z 0): 7 ≤ 10, so min and max
    assert info.bounds.min == (-0.6, -2.0, 0.0) and info.bounds.max == (1.0, 0.0, 9.0)


def test_many_points_bound_the_scene_without_its_outliers(package: Package, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (400, 3)).astype(np.float32)
    points[0] = (1000, -1000, 1000)  # one stray point far away
    info = scene_info("0123456789abcdef", _scene(replace(package, points=points)), 64, 48, 1.0, "ours",
                      _settings(tmp_path))  # fmt: skip
    cloud = np.vstack([points, [im.camera.center for im in package.images]]).astype(np.float64)
    assert np.allclose(info.bounds.min, np.percentile(cloud, 1, axis=0))
    assert np.allclose(info.bounds.max, np.percentile(cloud, 99, axis=0))
    assert max(info.bounds.max) < 2 and min(info.bounds.min) > -2  # the stray point is not in them


def test_up_is_the_mean_of_the_cameras_minus_y_axes(package: Package, tmp_path: Path) -> None:
    info = scene_info("0123456789abcdef", _scene(package), 64, 48, 1.0, "ours", _settings(tmp_path))
    assert np.allclose(info.up, (0.0, -1.0, 0.0))  # OpenCV: +y is down in the image, so up is -y
    tilted = []
    for im in package.images:
        a = 0.3
        R = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]) @ im.camera.R
        tilted.append(replace(im, camera=Camera(K=im.camera.K, R=R, t=im.camera.t, width=160, height=120)))
    info = scene_info("0123456789abcdef", _scene(replace(package, images=tilted)), 64, 48, 1.0, "ours",
                      _settings(tmp_path))  # fmt: skip
    expected = -np.mean([im.camera.R[1] for im in tilted], axis=0)
    assert np.allclose(info.up, expected / np.linalg.norm(expected)) and np.linalg.norm(
        info.up
    ) == pytest.approx(1)


def test_cameras_whose_up_axes_cancel_fall_back_to_minus_y(package: Package, tmp_path: Path) -> None:
    upright = package.images[0]
    flipped_R = np.diag([-1.0, -1.0, 1.0]) @ upright.camera.R  # rolled 180°: its y axis points up
    flipped = replace(upright, camera=Camera(K=upright.camera.K, R=flipped_R, t=upright.camera.t, width=160,
                                             height=120))  # fmt: skip
    info = scene_info("0123456789abcdef", _scene(replace(package, images=[upright, flipped])), 64, 48, 1.0,
                      "ours", _settings(tmp_path))  # fmt: skip
    assert info.up == (0.0, -1.0, 0.0)


def test_a_package_without_cameras_starts_at_the_origin(package: Package, tmp_path: Path) -> None:
    empty = replace(package, images=[], points=np.zeros((0, 3), np.float32))
    info = scene_info("0123456789abcdef", _scene(empty), 64, 48, 1.0, "ours", _settings(tmp_path))
    assert info.cameras == [] and info.initial_pose.position == (0.0, 0.0, 0.0)
    assert info.initial_pose.quaternion == (1.0, 0.0, 0.0, 0.0) and info.up == (0.0, -1.0, 0.0)
    assert info.bounds.min == info.bounds.max == (0.0, 0.0, 0.0)
