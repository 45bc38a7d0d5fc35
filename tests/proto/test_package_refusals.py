"""A damaged or tampered package is refused with a message naming the file and the problem, exactly:
unlisted and escaping paths, missing and resized files, pickled, mistyped or misshapen arrays, an
undecodable photo, inconsistent arrays, and listed files no image uses (still verified)."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from proto.manifest import MANIFEST_NAME
from proto.package import PackageError, read_package, write_package
from tests.proto.test_package import base_manifest, make_package


@pytest.fixture()
def written(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    doc = write_package(tmp_path, make_package(), base_manifest(), photo_format="raw")
    return tmp_path, doc


def _save(root: Path, doc: dict[str, Any]) -> None:
    (root / MANIFEST_NAME).write_text(json.dumps(doc))


def _replace(root: Path, doc: dict[str, Any], rel: str, data: bytes) -> None:
    """Write `data` to `rel` and record its size and checksum: only its content can be wrong now."""
    (root / rel).write_bytes(data)
    doc["files"][rel] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    _save(root, doc)


def _npy(array: Any) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=True)
    return buf.getvalue()


def _refusal(root: Path, verify: bool = True) -> str:
    with pytest.raises(PackageError) as e:
        read_package(root, verify=verify)
    return str(e.value)


def _image_file(doc: dict[str, Any], name: str, k: int = 0) -> str:
    return str(doc["package"]["images"][k]["files"][name])


@pytest.mark.parametrize("ref", ["data-nope/points.npy", 5])
def test_a_file_the_manifest_does_not_list_is_refused(written: tuple[Path, dict[str, Any]], ref: Any) -> None:
    root, doc = written
    doc["package"]["global"]["points"] = ref
    _save(root, doc)
    assert _refusal(root) == f"{root / MANIFEST_NAME}: file {ref!r} is not listed in 'files'"


@pytest.mark.parametrize("form", ["\\points.npy", "{dir}/../{dir}/global/points.npy"])
def test_a_path_in_a_form_that_could_leave_the_folder_is_refused(
    written: tuple[Path, dict[str, Any]], form: str
) -> None:
    root, doc = written
    rel = form.format(dir=doc["package"]["dir"])
    real = doc["package"]["global"]["points"]
    if "\\" in rel:  # a file named "\\points.npy" inside the folder on POSIX: refused all the same
        (root / rel).write_bytes((root / real).read_bytes())
    doc["files"][rel] = doc["files"][real]
    doc["package"]["global"]["points"] = rel
    _save(root, doc)
    assert _refusal(root) == f"{root / MANIFEST_NAME}: file path {rel!r} leaves the package folder"


def test_a_missing_file_is_named_with_the_reason(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = _image_file(doc, "labels")
    (root / rel).unlink()
    assert _refusal(root) == f"{root / rel}: missing or unreadable (No such file or directory)"


def test_a_resized_file_is_refused_with_both_sizes(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = _image_file(doc, "sp_flags", k=1)
    recorded = doc["files"][rel]["bytes"]
    (root / rel).write_bytes((root / rel).read_bytes() + b"\0\0\0")
    message = f"{root / rel}: {recorded + 3} bytes, the manifest records {recorded} (truncated or replaced)"
    assert _refusal(root, verify=False) == message


def test_a_file_entry_that_is_not_an_object_is_refused(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = _image_file(doc, "sp_flags")
    size = (root / rel).stat().st_size
    doc["files"][rel] = "f00d"
    _save(root, doc)
    assert _refusal(root) == f"{root / rel}: {size} bytes, the manifest records ? (truncated or replaced)"


def test_a_pickled_array_is_never_loaded(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = _image_file(doc, "sp_flags")
    _replace(root, doc, rel, _npy(np.array([{"evil": 1}, None], dtype=object)))
    assert _refusal(root) == (
        f"{root / rel}: not a valid .npy array (Object arrays cannot be loaded when allow_pickle=False)"
    )


@pytest.mark.parametrize(
    ("array", "says"),
    [
        (np.zeros((48, 64), np.float64), "dtype float64 ndim 2, expected ('uint16', 'int32') ndim 2"),
        (np.zeros((48, 64, 1), np.int32), "dtype int32 ndim 3, expected ('uint16', 'int32') ndim 2"),
    ],
)
def test_an_array_of_the_wrong_type_or_shape_is_refused(
    written: tuple[Path, dict[str, Any]], array: np.ndarray, says: str
) -> None:
    root, doc = written
    rel = _image_file(doc, "labels")
    _replace(root, doc, rel, _npy(array))
    assert _refusal(root) == f"{root / rel}: {says}"


def test_an_undecodable_photo_is_named(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = _image_file(doc, "photo")
    _replace(root, doc, rel, b"not an image at all")
    assert _refusal(root).startswith(f"{root / rel}: cannot decode the photo (")


def test_inconsistent_arrays_name_the_image_and_the_problem(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = _image_file(doc, "sample_index")
    arr = np.load(root / rel)
    arr[0] = 10_000
    _replace(root, doc, rel, _npy(arr))
    assert _refusal(root) == (
        f"{root / doc['package']['dir']}/images/0000: inconsistent arrays: images[0] (a.jpg): "
        "sample_index outside [0, 200)"
    )


def test_listed_files_no_image_uses_are_verified_too(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    rel = f"{doc['package']['dir']}/notes.txt"
    _replace(root, doc, rel, b"built on a Tuesday")
    read_package(root)  # listed, unused, intact: fine
    (root / rel).write_bytes(b"built on a Monday!")  # same size, other bytes
    assert _refusal(root) == f"{root / rel}: SHA-256 mismatch (corrupted)"
    read_package(root, verify=False)  # sizes only


def test_the_extras_are_read_and_verified(written: tuple[Path, dict[str, Any]]) -> None:
    root, doc = written
    pkg = read_package(root)
    assert sorted(pkg.extras) == ["proxy_faces", "proxy_vertices"]
    assert pkg.extras["proxy_faces"].tolist() == [[0, 1, 2]]
    rel = doc["package"]["extras"]["proxy_faces"]
    data = bytearray((root / rel).read_bytes())
    data[-1] ^= 1
    (root / rel).write_bytes(bytes(data))
    assert _refusal(root) == f"{root / rel}: SHA-256 mismatch (corrupted)"
