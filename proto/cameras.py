"""Pinhole camera model and the project's conventions.

Conventions (the same everywhere in the project and on the wire):
- OpenCV axes: +x right, +y down, +z forward (the camera looks along +z).
- World to camera: ``x_cam = R @ x_world + t``; pixel ``~ K @ x_cam``.
- Pixel centres at integer coordinates: the top-left pixel's centre is (0, 0).
- Quaternions are unit (w, x, y, z), Hamilton product, and rotate camera axes into world axes when they
  describe a camera-to-world pose (as on the wire).
- Metres where a scale is known, radians.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


class InvalidPoseError(ValueError):
    """A pose or camera with non-finite values, a non-rotation or a degenerate intrinsic matrix."""


def quat_to_matrix(q: ArrayLike4) -> F64:
    """Unit quaternion (w, x, y, z) → 3×3 rotation matrix. The quaternion is normalised first."""
    w, x, y, z = _unit_quat(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: F64) -> F64:
    """3×3 rotation matrix → unit quaternion (w, x, y, z) with w ≥ 0 (Shepperd's method, stable)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    out = np.array(q, dtype=np.float64)
    out /= np.linalg.norm(out)
    return -out if out[0] < 0 else out


ArrayLike4 = Any  # a sequence of four floats (w, x, y, z)


def _unit_quat(q: ArrayLike4) -> F64:
    arr = np.asarray(q, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(arr))
    if not np.all(np.isfinite(arr)) or n < 1e-9:
        raise InvalidPoseError(f"quaternion must be finite and non-zero, got {arr.tolist()}")
    return arr / n


def look_at(position: F64, target: F64, up: F64 = np.array([0.0, -1.0, 0.0])) -> F64:
    """World-to-camera rotation R for a camera at `position` looking at `target`.

    `up` is the world direction that should appear up in the image (OpenCV: image up is −y_cam).
    """
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))  # +x_cam = forward × up_world for up = -y_cam
    if np.linalg.norm(right) < 1e-9:
        raise InvalidPoseError("look_at: up is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward])  # rows are the camera axes in world coordinates


@dataclass(frozen=True)
class Camera:
    """A calibrated pinhole camera: intrinsics K (3×3), world-to-camera R (3×3) and t (3,), image size."""

    K: F64
    R: F64
    t: F64
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_pose(cls, K: F64, position: F64, quat_wxyz: ArrayLike4, width: int, height: int) -> Camera:
        """Camera from a camera-to-world pose (centre + unit quaternion), as poses travel on the wire."""
        c = np.asarray(position, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(c)):
            raise InvalidPoseError(f"camera position must be finite, got {c.tolist()}")
        R_c2w = quat_to_matrix(quat_wxyz)
        R = R_c2w.T
        return cls(K=K, R=R, t=-R @ c, width=width, height=height)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Camera:
        """From a `cameras.json` entry: {"K", "R", "t", "width", "height"}."""
        return cls(K=np.array(d["K"]), R=np.array(d["R"]), t=np.array(d["t"]),
                   width=int(d["width"]), height=int(d["height"]))

    def to_dict(self) -> dict[str, Any]:
        """As a `cameras.json` / manifest entry (nested lists)."""
        return {"width": self.width, "height": self.height, "K": self.K.tolist(),
                "R": self.R.tolist(), "t": self.t.tolist()}

    # --- derived quantities ---------------------------------------------------------------------
    @property
    def center(self) -> F64:
        """Camera centre in world coordinates: c = −Rᵀt."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> F64:
        """Viewing direction (+z_cam) in world coordinates."""
        return self.R[2].copy()

    @property
    def quat_c2w(self) -> F64:
        """Camera-to-world rotation as a unit quaternion (w, x, y, z)."""
        return matrix_to_quat(self.R.T)

    def validate(self) -> None:
        """Raise InvalidPoseError unless every value is finite, R is a rotation and K is usable."""
        for name, a in (("K", self.K), ("R", self.R), ("t", self.t)):
            if not np.all(np.isfinite(a)):
                raise InvalidPoseError(f"camera {name} has non-finite values")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-5) or np.linalg.det(self.R) < 0:
            raise InvalidPoseError("camera R is not a rotation matrix")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0 or self.K[2, 2] != 1.0:
            raise InvalidPoseError("camera K must have positive focal lengths and K[2,2] = 1")
        if self.width <= 0 or self.height <= 0:
            raise InvalidPoseError("camera size must be positive")

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera for an image resized to (width, height); keeps pixel centres at integers."""
        sx, sy = width / self.width, height / self.height
        S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]])
        return Camera(K=S @ self.K, R=self.R, t=self.t, width=width, height=height)

    # --- projection -----------------------------------------------------------------------------
    def world_to_camera(self, X: F64) -> F64:
        """(N,3) world points → (N,3) camera-frame points."""
        return np.asarray(X, dtype=np.float64) @ self.R.T + self.t

    def project(self, X: F64) -> tuple[F64, F64]:
        """(N,3) world points → ((N,2) pixel coords, (N,) depth z_cam). Points with z ≤ 0 get NaN pixels."""
        Xc = self.world_to_camera(X)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = Xc @ self.K.T
            uv = uvw[:, :2] / uvw[:, 2:3]
        uv[z <= 0] = np.nan
        return uv, z

    def backproject(self, uv: F64, depth: F64) -> F64:
        """(N,2) pixels with (N,) depths (z_cam, metres) → (N,3) world points."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        d = np.asarray(depth, dtype=np.float64).reshape(-1)
        rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(self.K).T
        Xc = rays * d[:, None]
        return (Xc - self.t) @ self.R

    def pixel_rays(self, uv: F64) -> F64:
        """(N,2) pixels → (N,3) unit viewing rays in world coordinates."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(self.K).T @ self.R
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def intrinsics_from_fov(fov_y: float, width: int, height: int) -> F64:
    """K for a vertical field of view (radians) and image size, principal point at the image centre."""
    if not (np.isfinite(fov_y) and 1e-3 < fov_y < math.pi - 1e-3):
        raise InvalidPoseError(f"vertical field of view must be in (0, π), got {fov_y}")
    f = 0.5 * height / math.tan(0.5 * fov_y)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def load_cameras_json(path: str) -> dict[str, Camera]:
    """Read a `cameras.json` (format of ../shared/datasets/*/cameras.json) → {file name: Camera}."""
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    return {e["file"]: Camera.from_dict(e) for e in doc["images"]}


def similarity_align(src: F64, dst: F64) -> tuple[float, F64, F64]:
    """Umeyama: scale s, rotation R, translation t minimising Σ‖s·R·src + t − dst‖². (N,3) each."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = (a**2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s
