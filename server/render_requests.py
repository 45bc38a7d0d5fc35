"""Camera-path renders for the API: validate a request, render it to MP4 with the renderer's
`render.video.render_path_video` (as `ibr render` does), reporting progress. Runs inside a queue task
(server.jobs.runner); the path format is proto.camera_path (docs/api.md, "camera path format")."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from proto.camera_path import CameraPathError, camera_path_from_doc
from render.video import render_path_video

log = logging.getLogger(__name__)

MAX_PATH_BYTES = 4 * 1024 * 1024
MAX_RENDER_FRAMES = 20_000
_CHECK_DEFAULTS = {"fov_y": 1.0, "size": [64, 64]}


class RenderPathError(ValueError):
    """A render request that cannot be rendered; the message says why."""


def check_render_request(body: dict[str, Any]) -> None:
    """Check a POST /v1/datasets/{id}/renders body (structure and every pose, without loading the
    package: missing size/fov get placeholders here, the package's own defaults at render time).
    RenderPathError saying what is wrong; the body itself is what the job stores."""
    path = body.get("path")
    if not path:
        raise RenderPathError("'path' must be a non-empty camera path document")
    if len(json.dumps(path)) > MAX_PATH_BYTES:
        raise RenderPathError(f"camera path larger than {MAX_PATH_BYTES} bytes")
    if (body.get("width") is None) != (body.get("height") is None):
        raise RenderPathError("give both width and height, or neither")
    probe = {"frames": path} if isinstance(path, list) else path
    if isinstance(probe, dict) and "frames" in probe:
        probe = {**_CHECK_DEFAULTS, **probe}
    elif isinstance(probe, dict):
        probe = {**_CHECK_DEFAULTS, "frames": [probe]}
    try:
        parsed = camera_path_from_doc(probe, None, fps=body.get("fps"))
    except CameraPathError as e:
        raise RenderPathError(f"path: {e}") from e
    if len(parsed.cameras) > MAX_RENDER_FRAMES:
        raise RenderPathError(f"at most {MAX_RENDER_FRAMES} frames per render")


def render_camera_path(
    dataset_dir: Path,
    options: dict[str, Any],
    out: Path,
    backend: str = "gl",
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Render the camera path in `options` over the dataset to `out` (MP4); returns {frames, fps, ...}.
    Raises CameraPathError / PackageError (permanent) with a user-facing message."""
    extra = {k: options[k] for k in ("width", "height", "fps", "mode") if options.get(k) is not None}
    out.parent.mkdir(parents=True, exist_ok=True)
    result = render_path_video(dataset_dir, options["path"], out, backend=backend, progress=progress, **extra)
    return dict(result)
