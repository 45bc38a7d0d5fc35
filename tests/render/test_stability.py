"""Stability: 10 000 random poses, hostile included → finite frames, InvalidPoseError or nothing.

Poses: inside the scene (between and behind the planes), behind every input camera, looking away,
grazing the façade, far away, extreme focal lengths, and poses with NaN/inf components, a
non-rotation R or a zero/huge image size (those must be refused with InvalidPoseError). Every other
pose must give a finite (H, W, 3) uint8 frame without stats["error"] (an error there would be a bug
caught by the engine's safety net).
"""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_scene as ss

from proto.cameras import Camera, InvalidPoseError, quat_to_matrix
from render.engine import RenderRequest, create_renderer

N_POSES = 10_000
W, H = 64, 48


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return quat_to_matrix(rng.normal(size=4))


def hostile_camera(rng: np.random.Generator, kind: int) -> tuple[Camera, bool]:
    """A camera of one of the pose families; returns (camera, expected_valid)."""
    K = ss.intrinsics(W, H)
    R = random_rotation(rng)
    c = np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(-2, 7)])
    valid = True
    if kind == 0:  # inside the scene, any orientation
        pass
    elif kind == 1:  # behind every input camera, looking anywhere
        c = np.array([rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(-10, -0.01)])
    elif kind == 2:  # looking away from the scene
        c = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 5)])
        R = ss.look_at(c, c + np.array([rng.normal() * 0.2, rng.normal() * 0.2, -1.0]))
    elif kind == 3:  # grazing: close to a plane, looking along it
        z = rng.choice([ss.FG_Z, ss.BG_Z]) + rng.uniform(-1e-3, 1e-3)
        c = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), z])
        d = np.array([rng.normal(), rng.normal(), rng.normal() * 1e-3])
        R = ss.look_at(c, c + d / np.linalg.norm(d), up=np.array([0.0, 0.0, 1.0]))
    elif kind == 4:  # far away or near the camera plane of the samples, odd focal lengths
        c = rng.normal(size=3) * 10.0 ** rng.uniform(-6, 6)
        K = K.copy()
        K[0, 0] = K[1, 1] = 10.0 ** rng.uniform(-3, 6)
    elif kind == 5:  # NaN / inf in K, R or t
        valid = False
        which = rng.integers(3)
        bad = rng.choice([np.nan, np.inf, -np.inf])
        K, R = K.copy(), R.copy()
        if which == 0:
            K[rng.integers(2), rng.integers(3)] = bad
        elif which == 1:
            R[rng.integers(3), rng.integers(3)] = bad
        else:
            c = c.copy()
            c[rng.integers(3)] = bad
    elif kind == 6:  # not a rotation, or a bad size
        valid = False
        if rng.random() < 0.5:
            R = R * rng.choice([0.0, 2.0, -1.0])
        else:
            size = rng.choice([0, -5, 9000, 100_000])
            return Camera(K=K, R=R, t=-R @ c, width=int(size), height=H), False
    with np.errstate(invalid="ignore"):
        t = -R @ c
    return Camera(K=K, R=R, t=t, width=W, height=H), valid


@pytest.mark.slow
def test_ten_thousand_random_poses_give_finite_frames_or_invalid_pose_errors():
    # a smaller capture of the same scene (3 photos of 80×60): the poses are under test, not the scene size
    package = ss.make_package(xs=(-0.3, 0.0, 0.3), width=80, height=60)
    renderer = create_renderer(package, backend="gl")  # no EGL is a failure, not a quieter test
    rng = np.random.default_rng(12345)
    counts = {"frames": 0, "refused": 0, "with_holes": 0, "empty": 0}
    n = N_POSES
    for i in range(n):
        kind = i % 7
        cam, valid = hostile_camera(rng, kind)
        try:
            frame = renderer.render(RenderRequest(camera=cam))
        except InvalidPoseError as e:
            assert not valid, f"pose {i} (family {kind}) wrongly refused: {e}"
            assert str(e)
            counts["refused"] += 1
            continue
        assert valid, f"pose {i} (family {kind}) should have been refused"
        assert frame.rgb.shape == (H, W, 3) and frame.rgb.dtype == np.uint8
        assert "error" not in frame.stats, f"pose {i} (family {kind}): {frame.stats['error']}"
        assert np.isfinite(frame.stats["hole_fraction"])
        counts["frames"] += 1
        counts["with_holes"] += frame.stats["holes_ran"]
        counts["empty"] += frame.stats["hole_fraction"] == 1.0
    assert counts["refused"] == pytest.approx(n * 2 / 7, rel=0.05)
    # the families exercise both the drawing path and the empty path
    assert counts["frames"] - counts["empty"] > n / 7 and counts["empty"] > n / 7
    renderer.close()
