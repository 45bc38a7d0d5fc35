"""Offline renders of a camera path: PNG frames into a folder (0000.png, 0001.png, …) or an H.264
MP4 through PyAV. `render_path_video` is the entry point of `ibr render` and of the service's
camera-path render jobs; the path format is proto.camera_path."""

from __future__ import annotations

import ctypes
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
from render.tiles import MAX_TILE_PIXELS, needs_tiling, render_tiled

log = logging.getLogger(__name__)


def render_frames(
    renderer: Renderer,
    cameras: list[Camera],
    mode: str,
    progress: Callable[[float], None] | None = None,
    max_tile_pixels: int = MAX_TILE_PIXELS,
) -> Iterator[Frame]:
    """Render each camera in order (frames with stats["error"] are logged, not raised). A camera of more
    than `max_tile_pixels` pixels is rendered in tiles (render.tiles), so a large frame never needs the
    renderer's full-size buffers; one frame is alive at a time."""
    for i, cam in enumerate(cameras):
        request = RenderRequest(camera=cam, mode=mode)
        if needs_tiling(cam, max_tile_pixels):
            frame = render_tiled(renderer, request, max_tile_pixels)
        else:
            frame = renderer.render(request)
        if "error" in frame.stats:
            log.warning("frame %d: %s", i, frame.stats["error"])
        if progress is not None:
            progress((i + 1) / len(cameras))
        yield frame
        del frame  # not held while the next one renders


def write_png_frames(frames: Iterator[Frame], out_dir: Path) -> list[float]:
    """0000.png, 0001.png, … into out_dir; returns each frame's render time (ms)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    times = []
    for i, frame in enumerate(frames):
        cv2.imwrite(str(out_dir / f"{i:04d}.png"), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
        times.append(float(frame.stats.get("timings_ms", {}).get("total", float("nan"))))
        del frame  # not held while the next one renders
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
            del frame, rgb, vf  # not held while the next one renders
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
    try:
        times = render_to(renderer, path, use_mode, Path(out), progress)
    finally:
        renderer.close()  # the GL targets and textures go now, not when the job's process ends
        del renderer
        _return_freed_memory()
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


def _return_freed_memory() -> None:
    """Hand the heap pages freed by a render back to the OS (glibc only; elsewhere nothing).

    A large frame's numpy temporaries and llvmpipe's targets are freed into glibc's arenas, which keep
    many of them. Measured (docs/renderer.md, "Large frames"): after a 4096² GL render RSS was 334,
    321, 392 MB over three renders in one process without `malloc_trim(0)` and 292 MB each time with
    it; after a 2560×1080 reference render 214–232 MB without, 115 MB (the RSS before it) with."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc (musl, macOS): nothing to trim
        return
    libc.malloc_trim(0)
