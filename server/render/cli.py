"""`ibr render PACKAGE (--pose FILE | --path FILE) --out DIR|file.mp4 [--mode M] [--size WxH] [--backend B]`

Renders one pose or a camera path offline: PNG frames into a folder (0000.png, 0001.png, …) or an
H.264 MP4 through PyAV. The pose and path JSON formats are documented in docs/api.md, section
"camera path format" (the same document the web client downloads):

    pose: {"position": [x, y, z], "quaternion": [w, x, y, z], "fov_y": radians | "K": 3×3,
           "size": [w, h]}                       — camera-to-world, OpenCV axes (+x right, +y down, +z fwd)
    path: {"format": "ibr-camera-path", "version": 1, "fps": 30, "size": [w, h], "fov_y": radians,
           "mode": "ours", "frames": [pose, …]}  — a frame's own fov_y / K / size override the path's

A bare JSON list of poses is a path too. Missing intrinsics default to the package's median vertical
field of view; a missing size to the package's first photo's size. `render_path_video` is the library
entry point the API's camera-path render jobs call (server.render_jobs).
"""

from __future__ import annotations

import os

# Before numpy loads: OpenBLAS's threads spin on a loaded machine — (N, 3) @ (3, 3) products (every
# projection) took 0.86 s with its default threads vs 0.027 s with one on the shared 2-core box.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from proto.cameras import Camera, InvalidPoseError, intrinsics_from_fov
from proto.package import Package, PackageError, read_package
from server.render.engine import (
    BACKENDS,
    MODES,
    Frame,
    Renderer,
    RenderRequest,
    create_renderer,
    mode_function,
)

log = logging.getLogger(__name__)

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


def render_frames(
    renderer: Renderer, cameras: list[Camera], mode: str, progress: Callable[[float], None] | None = None
) -> Iterator[Frame]:
    """Render each camera in order (frames with stats["error"] are logged, not raised)."""
    for i, cam in enumerate(cameras):
        frame = renderer.render(RenderRequest(camera=cam, mode=mode))
        if "error" in frame.stats:
            log.warning("frame %d: %s", i, frame.stats["error"])
        if progress is not None:
            progress((i + 1) / len(cameras))
        yield frame


def write_png_frames(frames: Iterator[Frame], out_dir: Path) -> list[float]:
    """0000.png, 0001.png, … into out_dir; returns each frame's render time (ms)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    times = []
    for i, frame in enumerate(frames):
        cv2.imwrite(str(out_dir / f"{i:04d}.png"), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
        times.append(float(frame.stats.get("timings_ms", {}).get("total", float("nan"))))
    return times


def write_mp4(frames: Iterator[Frame], out_file: Path, fps: float, crf: int = 18) -> list[float]:
    """H.264 (yuv420p) MP4 through PyAV, written to a temporary name and renamed when complete.
    Odd widths/heights are cropped by one pixel (yuv420p needs even sizes)."""
    import os
    from fractions import Fraction

    import av

    out_file.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_file.with_name(f".{out_file.stem}.partial{out_file.suffix}")
    times: list[float] = []
    container = av.open(str(tmp), mode="w")
    try:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": str(crf), "preset": "veryfast"}
        for frame in frames:
            rgb = frame.rgb
            h, w = rgb.shape[0] // 2 * 2, rgb.shape[1] // 2 * 2
            if times == []:
                stream.width, stream.height = w, h
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb[:h, :w]), format="rgb24")
            for packet in stream.encode(vf):
                container.mux(packet)
            times.append(float(frame.stats.get("timings_ms", {}).get("total", float("nan"))))
        for packet in stream.encode():
            container.mux(packet)
    except BaseException:
        container.close()
        tmp.unlink(missing_ok=True)
        raise
    container.close()
    os.replace(tmp, out_file)
    return times


def render_to(
    renderer: Renderer,
    path: CameraPath,
    mode: str,
    out: Path,
    progress: Callable[[float], None] | None = None,
) -> list[float]:
    """Render `path` to `out`: an .mp4 file, or a folder of PNG frames. Returns frame times (ms)."""
    frames = render_frames(renderer, path.cameras, mode, progress)
    if out.suffix.lower() == ".mp4":
        return write_mp4(frames, out, path.fps)
    return write_png_frames(frames, out)


def render_path_video(
    dataset_dir: Path,
    path_doc: Any,
    out: Path,
    backend: str = "gl",
    progress: Callable[[float], None] | None = None,
    width: int | None = None,
    height: int | None = None,
    fps: float | None = None,
    mode: str | None = None,
) -> dict[str, Any]:
    """Library entry point: render a camera path document over a package folder to `out` (.mp4 or a
    PNG folder). Raises CameraPathError / PackageError with a user-facing message."""
    package = read_package(dataset_dir)
    size = (int(width), int(height)) if width and height else None
    path = camera_path_from_doc(path_doc, package, size=size, fps=fps)
    use_mode = mode or path.mode or "ours"
    try:
        renderer = create_renderer(package, backend=backend)
    except (ImportError, RuntimeError, OSError) as e:
        raise CameraPathError(f"backend {backend!r} unavailable ({e}); try --backend reference") from e
    if mode_function(use_mode, backend) is None:
        known = sorted(m for m in MODES if mode_function(m, backend) is not None)
        raise CameraPathError(f"unknown mode {use_mode!r} for backend {backend!r}; known: {known}")
    t0 = time.perf_counter()
    times = render_to(renderer, path, use_mode, Path(out), progress)
    return {
        "frames": len(times),
        "fps": path.fps,
        "width": path.cameras[0].width,
        "height": path.cameras[0].height,
        "mode": use_mode,
        "backend": backend,
        "frame_ms_median": float(np.nanmedian(times)) if times else None,
        "seconds": time.perf_counter() - t0,
    }


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ibr render",
        description="Render a pose or a camera path offline "
        "(PNG frames or MP4). Formats: docs/api.md, 'camera path format'.",
    )
    p.add_argument("package", type=Path, help="a packaged dataset folder (as `ibr build` writes)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--pose", type=Path, help="JSON file of one camera-to-world pose")
    g.add_argument("--path", type=Path, help="JSON file of a camera path {frames: [...], fps, size, fov_y}")
    p.add_argument("--out", type=Path, required=True, help="output folder (PNG frames) or file.mp4")
    p.add_argument("--mode", default=None, help="render mode (default: the path's mode, else 'ours')")
    p.add_argument("--size", default=None, help="output size WxH (overrides the pose/path size)")
    p.add_argument("--fps", type=float, default=None, help="frame rate of the MP4 (overrides the path's)")
    p.add_argument("--backend", default="gl", choices=BACKENDS, help="render backend (default gl)")
    p.add_argument("-v", "--verbose", action="store_true", help="log per-frame warnings and timings")
    return p


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError as e:
        raise CameraPathError(f"--size must be WxH (e.g. 800x600), got {text!r}") from e


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    try:
        size = _parse_size(args.size) if args.size else None
        if args.out.suffix and args.out.suffix.lower() != ".mp4":
            raise CameraPathError(f"--out must be a folder (PNG frames) or a .mp4 file, got {args.out}")
        doc = load_camera_doc(args.pose or args.path)
        if args.pose is not None and isinstance(doc, dict) and "frames" in doc:
            raise CameraPathError(f"{args.pose}: holds a camera path (frames); use --path")
        w, h = size if size else (None, None)
        result = render_path_video(
            args.package, doc, args.out, backend=args.backend, width=w, height=h, fps=args.fps, mode=args.mode
        )
    except (CameraPathError, PackageError) as e:
        print(f"ibr render: {e}", file=sys.stderr)
        return 2 if isinstance(e, CameraPathError) else 1
    print(
        f"{args.out}: {result['frames']} frame(s) {result['width']}×{result['height']}, "
        f"mode {result['mode']}, backend {result['backend']}, median {result['frame_ms_median']:.1f} ms/frame"
    )
    return 0
