"""Offline renders of a camera path: PNG frames into a folder (0000.png, 0001.png, …) or an H.264
MP4 through PyAV. `render_path_video` is the entry point of `ibr render` and of the service's
camera-path render jobs; the path format is proto.camera_path."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np

from proto.camera_path import CameraPath, CameraPathError, camera_path_from_doc
from proto.cameras import Camera
from proto.package import read_package
from render.engine import Frame, Renderer, RenderRequest, create_renderer
from render.modes import UnknownModeError, check_modes

log = logging.getLogger(__name__)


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
        check_modes([use_mode], backend)  # before the renderer: building it takes seconds
    except UnknownModeError as e:
        raise CameraPathError(str(e)) from e
    try:
        renderer = create_renderer(package, backend=backend)
    except (ImportError, RuntimeError, OSError) as e:
        raise CameraPathError(f"backend {backend!r} unavailable ({e}); try --backend reference") from e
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
