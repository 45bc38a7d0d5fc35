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
from proto.manifest import MANIFEST_NAME, read_manifest
from render.video import render_path_video
from server.core.config import Settings
from server.jobs.records import is_terminal
from server.storage import Storage

log = logging.getLogger(__name__)

MAX_PATH_BYTES = 4 * 1024 * 1024
MAX_RENDER_FRAMES = 20_000
FALLBACK_SIZE = (1920, 1080)
"""Frame size assumed for a render's cost when neither the request nor the dataset's manifest says."""


class RenderPathError(ValueError):
    """A render request that cannot be rendered; the message says why."""


class RenderBudgetError(Exception):
    """A render request over a budget: `status` 413 (the request alone) or 429 (with the owner's
    queued and running renders)."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


def check_render_budget(settings: Settings, storage: Storage, owner: str, cost: int) -> None:
    """RenderBudgetError unless a render of `cost` pixel-frames fits the request and owner budgets."""
    if cost > settings.max_render_pixel_frames:
        raise RenderBudgetError(
            413,
            f"render of {cost} pixel-frames (width × height × frames) is over the limit of "
            f"{settings.max_render_pixel_frames}: render fewer or smaller frames",
        )
    outstanding = sum(
        int(r.get("cost_pixel_frames") or 0)
        for r in storage.list_jobs()
        if r.get("kind") == "render" and r.get("owner") == owner and not is_terminal(r)
    )
    if outstanding + cost > settings.max_owner_render_pixel_frames:
        raise RenderBudgetError(
            429,
            f"queued and running renders use {outstanding} of this owner's "
            f"{settings.max_owner_render_pixel_frames} pixel-frames: wait for them or cancel one",
        )


def dataset_frame_size(dataset_dir: Path) -> tuple[int, int]:
    """The size a render of this dataset gets when its request names none (the first photo's)."""
    try:
        images = read_manifest(str(dataset_dir / MANIFEST_NAME)).get("images") or []
        return int(images[0]["width"]), int(images[0]["height"])
    except (ValueError, KeyError, IndexError, TypeError):
        return FALLBACK_SIZE


def check_render_request(body: dict[str, Any], default_size: tuple[int, int] = FALLBACK_SIZE) -> int:
    """Check a POST /v1/datasets/{id}/renders body (structure and every pose, without loading the
    package: a missing size is `default_size`, a missing fov a placeholder here, the package's own at
    render time). Returns the request's cost in pixel-frames (sum of width × height over its frames);
    RenderPathError saying what is wrong. The body itself is what the job stores."""
    path = body.get("path")
    if not path:
        raise RenderPathError("'path' must be a non-empty camera path document")
    if len(json.dumps(path)) > MAX_PATH_BYTES:
        raise RenderPathError(f"camera path larger than {MAX_PATH_BYTES} bytes")
    if (body.get("width") is None) != (body.get("height") is None):
        raise RenderPathError("give both width and height, or neither")
    probe = {"frames": path} if isinstance(path, list) else path
    defaults = {"fov_y": 1.0, "size": list(default_size)}
    if isinstance(probe, dict) and "frames" in probe:
        probe = {**defaults, **probe}
    elif isinstance(probe, dict):
        probe = {**defaults, "frames": [probe]}
    try:
        size = (int(body["width"]), int(body["height"])) if body.get("width") else None
        parsed = camera_path_from_doc(probe, None, size=size, fps=body.get("fps"))
    except CameraPathError as e:
        raise RenderPathError(f"path: {e}") from e
    if len(parsed.cameras) > MAX_RENDER_FRAMES:
        raise RenderPathError(f"at most {MAX_RENDER_FRAMES} frames per render")
    return sum(c.width * c.height for c in parsed.cameras)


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
