"""Camera-path renders for the API: validate a request, render it to MP4 with `ibr render`'s library
function (server.render.cli), reporting progress. Runs inside a queue task (worker.jobs)."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

MAX_PATH_BYTES = 4 * 1024 * 1024


class RenderPathError(ValueError):
    """A render request that cannot be rendered; the message says why."""


def validate_render_request(body: dict[str, Any]) -> dict[str, Any]:
    """Check a POST /v1/datasets/{id}/renders body; returns the options stored in the job."""
    path = body.get("path")
    if not path:
        raise RenderPathError("'path' must be a non-empty camera path document")
    if len(json.dumps(path)) > MAX_PATH_BYTES:
        raise RenderPathError(f"camera path larger than {MAX_PATH_BYTES} bytes")
    return body


def render_camera_path(dataset_dir: Path, options: dict[str, Any], out: Path, backend: str = "gl",
                       progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """Render the camera path in `options` over the dataset to `out` (MP4); returns {frames, fps, ...}."""
    from server.render import cli as render_cli

    fn = getattr(render_cli, "render_path_video", None)
    if fn is None:
        raise RuntimeError("server.render.cli has no render_path_video(); cannot render camera paths")
    result = fn(dataset_dir, options["path"], out, backend=backend, progress=progress,
                **{k: v for k, v in options.items() if k in ("width", "height", "fps", "mode")})
    return dict(result) if isinstance(result, dict) else {}
