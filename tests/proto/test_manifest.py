"""manifest.json helpers: entries, validation, atomic writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from proto.cameras import Camera, intrinsics_from_fov
from proto.manifest import (
    FORMAT_VERSION,
    image_entry,
    new_manifest,
    read_manifest,
    validate_manifest,
    write_json_atomic,
)


def _camera() -> Camera:
    return Camera(K=intrinsics_from_fov(0.8, 768, 512), R=np.eye(3), t=np.array([0.0, 0.0, 1.0]),
                  width=768, height=512)


def test_image_entry_round_trips_the_camera_through_json() -> None:
    e = json.loads(json.dumps(image_entry("0001.jpg", 768, 512, _camera(), 10, 200)))
    assert e["registered"] is True
    back = Camera.from_dict(e)
    assert np.allclose(back.K, _camera().K) and np.allclose(back.t, [0, 0, 1])
    assert (e["n_samples_sfm"], e["n_samples_mvs"]) == (10, 200)


def test_unregistered_image_has_null_pose() -> None:
    e = image_entry("x.jpg", 768, 512, None, 0, 0)
    assert e["registered"] is False and e["K"] is None and e["R"] is None and e["t"] is None


def test_write_then_read(tmp_path: Path) -> None:
    doc = new_manifest([image_entry("a.jpg", 768, 512, _camera(), 1, 2)], {"ingest": 0.123456789},
                       rejected=[{"file": "b.jpg", "reason": "not a JPEG or PNG image"}])
    path = tmp_path / "sub" / "manifest.json"
    write_json_atomic(doc, str(path))
    back = read_manifest(str(path))
    assert back["format_version"] == FORMAT_VERSION
    assert back["timings"] == {"ingest": 0.1235}
    assert back["rejected"][0]["file"] == "b.jpg"
    assert [p.name for p in path.parent.iterdir()] == ["manifest.json"]  # no temporary file left


def test_failed_write_keeps_the_previous_file(tmp_path: Path) -> None:
    path = tmp_path / "manifest.json"
    write_json_atomic({"ok": 1}, str(path))
    with pytest.raises(TypeError):
        write_json_atomic({"bad": object()}, str(path))
    assert json.loads(path.read_text()) == {"ok": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["manifest.json"]


@pytest.mark.parametrize(("doc", "message"), [
    ([], "not a JSON object"),
    ({"format_version": 99, "images": [], "timings": {}}, "format_version 99"),
    ({"format_version": FORMAT_VERSION, "images": {}, "timings": {}}, "'images' must be a list"),
    ({"format_version": FORMAT_VERSION, "images": [{"file": "a.jpg"}], "timings": {}}, "images[0] lacks"),
])
def test_validation_names_the_problem(doc: object, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        validate_manifest(doc, "x/manifest.json")


def test_unreadable_manifest_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "manifest.json"
    p.write_text("{ not json")
    with pytest.raises(ValueError, match="manifest.json: cannot read manifest"):
        read_manifest(str(p))
