"""The camera-path format (docs/api.md, "camera path format"): one pose, or a path of poses, as JSON.

    pose: {"position": [x, y, z], "quaternion": [w, x, y, z], "fov_y": radians | "K": 3×3,
           "size": [w, h]}                       — camera-to-world, OpenCV axes (+x right, +y down, +z fwd)
    path: {"format": "ibr-camera-path", "version": 1, "fps": 30, "size": [w, h], "fov_y": radians,
           "mode": "ours", "frames": [pose, …]}  — a frame's own fov_y / K / size override the path's

A bare JSON list of poses is a path too. Missing intrinsics default to the package's median vertical
field of view; a missing size to the package's first photo's size. The web client downloads the same
document; `ibr render` and the API's camera-path renders read it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proto.cameras import Camera, InvalidPoseError, intrinsics_from_fov
from proto.package import Package

DEFAULT_FPS = 30.0
MAX_FRAMES = 100_000


class CameraPathError(ValueError):
    """A pose or camera path document that cannot be used; the message names the field."""


@dataclass
class CameraPath:
    """Cameras to render in order, at `fps` frames per second."""

    cameras: list[Camera]
    fps: float
    mode: str | None = None


def package_fov_y(package: Package) -> float:
    """Median vertical field of view (radians) of the package's photos (1.0 rad without photos)."""
    fovs = [2.0 * math.atan(0.5 * im.camera.height / im.camera.K[1, 1]) for im in package.images]
    return float(np.median(fovs)) if fovs else 1.0


def _vector(doc: dict[str, Any], key: str, n: int, where: str) -> np.ndarray:
    if key not in doc:
        raise CameraPathError(f"{where}: missing {key!r}")
    try:
        v = np.asarray(doc[key], dtype=np.float64).reshape(n)
    except (TypeError, ValueError) as e:
        raise CameraPathError(f"{where}: {key!r} must be {n} numbers, got {doc[key]!r}") from e
    if not np.all(np.isfinite(v)):
        raise CameraPathError(f"{where}: {key!r} must be finite, got {v.tolist()}")
    return v


def _size(value: Any, where: str) -> tuple[int, int]:
    try:
        w, h = (int(value[0]), int(value[1]))
    except (TypeError, ValueError, IndexError) as e:
        raise CameraPathError(f"{where}: size must be [width, height], got {value!r}") from e
    if not (0 < w <= 8192 and 0 < h <= 8192):
        raise CameraPathError(f"{where}: size must be within 1..8192 per side, got {w}×{h}")
    return w, h


def pose_camera(doc: Any, defaults: dict[str, Any], where: str = "pose") -> Camera:
    """A Camera from one pose document; `defaults` supplies size / fov_y / K the pose lacks."""
    if not isinstance(doc, dict):
        raise CameraPathError(
            f"{where}: expected an object with position and quaternion, got {type(doc).__name__}"
        )
    merged = {**defaults, **doc}
    position = _vector(doc, "position", 3, where)
    quat = _vector(doc, "quaternion", 4, where)
    if np.linalg.norm(quat) < 1e-9:
        raise CameraPathError(f"{where}: quaternion must be non-zero (unit w, x, y, z)")
    if "size" not in merged:
        raise CameraPathError(f"{where}: no size (give size [w, h] in the pose, the path or --size)")
    w, h = _size(merged["size"], where)
    if "K" in doc or ("K" in merged and "fov_y" not in doc):
        try:
            K = np.asarray(merged["K"], dtype=np.float64).reshape(3, 3)
        except (TypeError, ValueError) as e:
            raise CameraPathError(f"{where}: K must be 3×3") from e
    elif "fov_y" in merged:
        try:
            K = intrinsics_from_fov(float(merged["fov_y"]), w, h)
        except (TypeError, ValueError, InvalidPoseError) as e:
            raise CameraPathError(f"{where}: {e}") from e
    else:
        raise CameraPathError(f"{where}: no intrinsics (give fov_y in radians or K)")
    try:
        cam = Camera.from_pose(K, position, quat, w, h)
        cam.validate()
    except InvalidPoseError as e:
        raise CameraPathError(f"{where}: {e}") from e
    return cam


def camera_path_from_doc(
    doc: Any, package: Package | None = None, size: tuple[int, int] | None = None, fps: float | None = None
) -> CameraPath:
    """Parse a pose or path document (see the module docstring). `size`/`fps` override the document's;
    `package` supplies the default field of view and size."""
    defaults: dict[str, Any] = {}
    if package is not None and package.images:
        defaults["fov_y"] = package_fov_y(package)
        defaults["size"] = [package.images[0].camera.width, package.images[0].camera.height]
    if isinstance(doc, list):
        doc = {"frames": doc}
    if not isinstance(doc, dict):
        raise CameraPathError(f"a camera path must be a JSON object or list, got {type(doc).__name__}")
    if "frames" in doc:
        frames = doc["frames"]
        if not isinstance(frames, list) or not frames:
            raise CameraPathError("'frames' must be a non-empty list of poses")
        if len(frames) > MAX_FRAMES:
            raise CameraPathError(f"'frames' has {len(frames)} poses; at most {MAX_FRAMES}")
        for key in ("size", "fov_y", "K"):
            if key in doc:
                defaults[key] = doc[key]
                if key == "K":
                    defaults.pop("fov_y", None)
                if key == "fov_y":
                    defaults.pop("K", None)
    else:
        frames = [doc]
    if size is not None:
        defaults["size"] = list(size)
        frames = [{k: v for k, v in f.items() if k != "size"} if isinstance(f, dict) else f for f in frames]
    cams = [
        pose_camera(f, defaults, f"frames[{i}]" if "frames" in doc else "pose") for i, f in enumerate(frames)
    ]
    rate = float(fps if fps is not None else doc.get("fps", DEFAULT_FPS))
    if not (math.isfinite(rate) and 0 < rate <= 240):
        raise CameraPathError(f"fps must be in (0, 240], got {rate}")
    mode = doc.get("mode")
    return CameraPath(cameras=cams, fps=rate, mode=str(mode) if mode else None)


def load_camera_doc(path: Path) -> Any:
    """Read a pose/path JSON file; CameraPathError naming the file when unreadable."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CameraPathError(f"{path}: cannot read camera JSON ({e})") from e


