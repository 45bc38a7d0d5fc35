"""Property tests of the camera model and conventions (proto.cameras)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from proto.cameras import (
    Camera,
    InvalidPoseError,
    intrinsics_from_fov,
    look_at,
    matrix_to_quat,
    quat_to_matrix,
    similarity_align,
)

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 1e-2)
positions = st.tuples(*[st.floats(-50, 50, allow_nan=False)] * 3)


def _K() -> np.ndarray:
    return intrinsics_from_fov(0.9, 640, 480)


@given(quats)
def test_quat_to_matrix_is_a_rotation(q: tuple[float, float, float, float]) -> None:
    R = quat_to_matrix(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


@given(quats)
def test_quaternion_matrix_round_trip(q: tuple[float, float, float, float]) -> None:
    qn = np.asarray(q) / np.linalg.norm(q)
    back = matrix_to_quat(quat_to_matrix(q))
    assert back[0] >= 0
    assert np.allclose(back, qn, atol=1e-7) or np.allclose(back, -qn, atol=1e-7)  # q and −q: same rotation
    assert np.allclose(quat_to_matrix(back), quat_to_matrix(q), atol=1e-9)


@given(quats, positions)
def test_from_pose_center_and_quat_are_consistent(q: tuple[float, ...], c: tuple[float, ...]) -> None:
    cam = Camera.from_pose(_K(), np.array(c), q, 640, 480)
    cam.validate()
    assert np.allclose(cam.center, c, atol=1e-9 * (1 + np.abs(c).max()))
    assert np.allclose(quat_to_matrix(cam.quat_c2w), cam.R.T, atol=1e-9)
    # the camera's own centre maps to the camera-frame origin
    assert np.allclose(cam.world_to_camera(np.array([c]))[0], 0, atol=1e-7 * (1 + np.abs(c).max()))


@given(quats, positions, st.lists(st.tuples(st.floats(0, 639), st.floats(0, 479), st.floats(0.1, 100)),
                                  min_size=1, max_size=20))
def test_project_inverts_backproject(q: tuple[float, ...], c: tuple[float, ...],
                                     pts: list[tuple[float, float, float]]) -> None:
    cam = Camera.from_pose(_K(), np.array(c), q, 640, 480)
    a = np.array(pts)
    X = cam.backproject(a[:, :2], a[:, 2])
    uv, z = cam.project(X)
    assert np.allclose(uv, a[:, :2], atol=1e-6)
    assert np.allclose(z, a[:, 2], rtol=1e-9, atol=1e-9)


def test_points_behind_the_camera_project_to_nan() -> None:
    cam = Camera(K=_K(), R=np.eye(3), t=np.zeros(3), width=640, height=480)
    uv, z = cam.project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.1, 0.2, 2.0]]))
    assert np.isnan(uv[:2]).all() and np.isfinite(uv[2]).all()
    assert z.tolist() == [-1.0, 0.0, 2.0]


@given(st.integers(16, 2000), st.integers(16, 2000), st.integers(16, 2000), st.integers(16, 2000))
@settings(max_examples=50)
def test_scaled_keeps_pixel_centres(w: int, h: int, w2: int, h2: int) -> None:
    """The centre of pixel (0,0) and the image's far corner map to their counterparts after resizing."""
    cam = Camera(K=intrinsics_from_fov(1.0, w, h), R=np.eye(3), t=np.zeros(3), width=w, height=h)
    small = cam.scaled(w2, h2)
    # corners of the image (pixel edges at −0.5 and size − 0.5) are the same rays in both cameras
    X = cam.backproject(np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]), np.array([1.0, 1.0]))
    uv, _ = small.project(X)
    assert np.allclose(uv, [[-0.5, -0.5], [w2 - 0.5, h2 - 0.5]], atol=1e-6)
    assert (small.width, small.height) == (w2, h2)


@given(quats, positions, st.floats(0.1, 10.0), st.integers(0, 2**31 - 1))
def test_similarity_align_recovers_a_known_similarity(q: tuple[float, ...], t: tuple[float, ...], s: float,
                                                      seed: int) -> None:
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(12, 3))
    R = quat_to_matrix(q)
    dst = s * src @ R.T + np.array(t)
    s2, R2, t2 = similarity_align(src, dst)
    assert s2 == pytest.approx(s, rel=1e-6)
    assert np.allclose(R2, R, atol=1e-6)
    assert np.allclose(s2 * src @ R2.T + t2, dst, atol=1e-6 * (1 + np.abs(dst).max()))


def test_look_at_points_the_camera_at_the_target() -> None:
    pos, target = np.array([1.0, -2.0, 3.0]), np.array([4.0, -1.0, 10.0])
    R = look_at(pos, target)
    cam = Camera(K=_K(), R=R, t=-R @ pos, width=640, height=480)
    uv, z = cam.project(target[None])
    assert np.allclose(uv[0], [319.5, 239.5], atol=1e-9) and z[0] > 0
    with pytest.raises(InvalidPoseError):
        look_at(np.zeros(3), np.array([0.0, 1.0, 0.0]))


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [np.nan, 1, 0, 0], [np.inf, 0, 0, 0]])
def test_degenerate_quaternions_are_refused(bad: list[float]) -> None:
    with pytest.raises(InvalidPoseError):
        quat_to_matrix(bad)


def test_validate_refuses_non_rotations_and_non_finite_values() -> None:
    with pytest.raises(InvalidPoseError):
        Camera(K=_K(), R=np.diag([1.0, 1.0, -1.0]), t=np.zeros(3), width=640, height=480).validate()
    with pytest.raises(InvalidPoseError):
        Camera(K=_K(), R=np.eye(3), t=np.array([0, np.nan, 0]), width=640, height=480).validate()
    with pytest.raises(InvalidPoseError):
        Camera.from_pose(_K(), np.array([np.inf, 0, 0]), [1, 0, 0, 0], 640, 480)
