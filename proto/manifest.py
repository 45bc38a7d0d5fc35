"""`manifest.json`: the versioned description every build writes (documented in docs/dataset-format.md).

Kept as plain JSON-compatible dicts built by small helpers, so that `proto` stays import-light and
other languages can read it without a schema library.
"""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any

from proto.cameras import Camera

MANIFEST_NAME = "manifest.json"
FORMAT_VERSION = 1

STAGE_TIMING_KEYS = ("ingest", "calibrate", "densify", "depth_samples", "superpixels")
"""Stages every manifest times; later stages add their own keys to `timings`."""


def image_entry(file: str, width: int, height: int, camera: Camera | None,
                n_samples_sfm: int, n_samples_mvs: int, **extra: Any) -> dict[str, Any]:
    """One element of `images`: K/R/t as nested lists, null when not registered."""
    return {
        "file": file,
        "width": int(width),
        "height": int(height),
        "K": camera.K.tolist() if camera is not None else None,
        "R": camera.R.tolist() if camera is not None else None,
        "t": camera.t.tolist() if camera is not None else None,
        "registered": camera is not None,
        "n_samples_sfm": int(n_samples_sfm),
        "n_samples_mvs": int(n_samples_mvs),
        **extra,
    }


def new_manifest(images: list[dict[str, Any]], timings: dict[str, float], **extra: Any) -> dict[str, Any]:
    """A manifest document with the required keys first."""
    return {"format_version": FORMAT_VERSION, "images": images,
            "timings": {k: round(float(v), 4) for k, v in timings.items()}, **extra}


def validate_manifest(doc: Any, source: str = MANIFEST_NAME) -> dict[str, Any]:
    """Check the required structure; raise ValueError naming `source` on the first problem."""
    if not isinstance(doc, dict):
        raise ValueError(f"{source}: not a JSON object")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{source}: format_version {doc.get('format_version')!r} is not supported "
                         f"(this reader understands {FORMAT_VERSION})")
    if not isinstance(doc.get("images"), list) or not isinstance(doc.get("timings"), dict):
        raise ValueError(f"{source}: 'images' must be a list and 'timings' an object")
    for i, e in enumerate(doc["images"]):
        missing = {"file", "width", "height", "K", "R", "t", "registered",
                   "n_samples_sfm", "n_samples_mvs"} - set(e)
        if missing:
            raise ValueError(f"{source}: images[{i}] lacks {sorted(missing)}")
    return doc


def write_json_atomic(doc: Any, path: str) -> None:
    """Write JSON to `path` via a temporary file and rename, so readers never see half a file."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_manifest(path: str) -> dict[str, Any]:
    """Load and validate a manifest; ValueError naming the file when it is unreadable or invalid."""
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read manifest ({e})") from e
    return validate_manifest(doc, path)
