"""Photo uploads: multipart photos or one zip, streamed to disk in chunks, checked, published atomically.

Refusals raise `UploadError(status, detail)` and leave nothing in storage: files are written to a
hidden staging folder that is renamed into place only when every file passed.

Checks: total request size (Content-Length up front, then counted while reading), number of files,
zip entries (``..``, absolute paths, drive letters and symlinks refuse the whole upload; ``__MACOSX/``
and hidden files are skipped; the uncompressed total counts against the same size limit), and each
file's content (JPEG or PNG by its header, not its extension; ``cameras.json`` is accepted as known
cameras). Image headers only are read: no pixels are decoded here.
"""

from __future__ import annotations

import json
import logging
import shutil
import stat
import zipfile
from collections.abc import Awaitable, Callable, MutableMapping
from pathlib import Path, PurePosixPath
from typing import IO, Any

from PIL import Image, UnidentifiedImageError

from server.ids import now_ms
from server.storage import Storage

log = logging.getLogger(__name__)

IMAGE_FORMATS = ("JPEG", "PNG")
CAMERAS_FILE = "cameras.json"
MAX_CAMERAS_BYTES = 16 * 1024 * 1024
CHUNK = 1024 * 1024


class UploadError(Exception):
    """A refused upload: HTTP `status` and a `detail` the user can act on."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]


def limited_receive(receive: Receive, limit: int) -> Receive:
    """Wrap an ASGI receive so that a body over `limit` bytes raises UploadError(413) while streaming."""
    seen = {"n": 0}

    async def wrapped() -> MutableMapping[str, Any]:
        message = await receive()
        if message.get("type") == "http.request":
            seen["n"] += len(message.get("body", b""))
            if seen["n"] > limit:
                raise UploadError(413, f"upload exceeds the limit of {limit} bytes")
        return message

    return wrapped


def _safe_name(name: str) -> str:
    """The base name of an uploaded file; UploadError(400) if nothing usable is left."""
    base = PurePosixPath(name.replace("\\", "/")).name
    if not base or base in (".", "..") or base.startswith(".") or "\x00" in base or len(base) > 200:
        raise UploadError(400, f"unusable file name {name!r}")
    return base


def _check_zip_entry(info: zipfile.ZipInfo) -> None:
    name = info.filename.replace("\\", "/")
    parts = PurePosixPath(name).parts
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        raise UploadError(400, f"zip entry {info.filename!r} has an absolute path; refused")
    if ".." in parts:
        raise UploadError(400, f"zip entry {info.filename!r} climbs out with '..'; refused")
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        raise UploadError(400, f"zip entry {info.filename!r} is a symbolic link; refused")


def _skipped_zip_entry(info: zipfile.ZipInfo) -> bool:
    name = info.filename.replace("\\", "/")
    parts = PurePosixPath(name).parts
    return info.is_dir() or not parts or parts[0] == "__MACOSX" or any(p.startswith(".") for p in parts)


def _copy(src: IO[bytes], dst: Path, budget: dict[str, int], limit: int) -> int:
    n = 0
    with open(dst, "wb") as out:
        while True:
            chunk = src.read(CHUNK)
            if not chunk:
                break
            n += len(chunk)
            budget["used"] += len(chunk)
            if budget["used"] > limit:
                raise UploadError(413, f"upload exceeds the limit of {limit} bytes (uncompressed)")
            out.write(chunk)
    return n


def _describe_image(path: Path, original: str) -> dict[str, Any]:
    """Header-only check: JPEG/PNG, size; UploadError(415) otherwise."""
    try:
        with Image.open(path) as im:
            fmt, (w, h) = im.format, im.size
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as e:
        raise UploadError(415, f"{original}: not a JPEG or PNG image ({type(e).__name__})") from e
    if fmt not in IMAGE_FORMATS:
        raise UploadError(415, f"{original}: unsupported image format {fmt} (accepted: JPEG, PNG)")
    return {"name": path.name, "bytes": path.stat().st_size, "width": int(w), "height": int(h), "format": fmt}


def _check_cameras(path: Path) -> None:
    if path.stat().st_size > MAX_CAMERAS_BYTES:
        raise UploadError(413, f"{CAMERAS_FILE} larger than {MAX_CAMERAS_BYTES} bytes")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UploadError(422, f"{CAMERAS_FILE}: not valid JSON ({e})") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise UploadError(422, f"{CAMERAS_FILE}: expected an object with an 'images' list")


class PhotosetWriter:
    """Collects the files of one upload in a staging folder; `publish` makes them visible at once."""

    def __init__(self, storage: Storage, limit: int, max_files: int, max_zip_entries: int) -> None:
        self.storage = storage
        self.limit = limit
        self.max_files = max_files
        self.max_zip_entries = max_zip_entries
        self.id, self.tmp = storage.photoset_staging()
        self.files: list[dict[str, Any]] = []
        self.names: set[str] = set()
        self.has_cameras = False
        self.budget = {"used": 0}

    def _target(self, name: str) -> Path:
        base = _safe_name(name)
        if base in self.names:
            raise UploadError(400, f"two files named {base!r}")
        self.names.add(base)
        if base == CAMERAS_FILE:
            return self.tmp / CAMERAS_FILE
        if len(self.files) >= self.max_files:
            raise UploadError(413, f"more than {self.max_files} files")
        return self.tmp / "photos" / base

    def _add(self, name: str, src: IO[bytes]) -> None:
        dst = self._target(name)
        _copy(src, dst, self.budget, self.limit)
        if dst.name == CAMERAS_FILE and dst.parent == self.tmp:
            _check_cameras(dst)
            self.has_cameras = True
        else:
            self.files.append(_describe_image(dst, name))

    def add_file(self, filename: str, src: IO[bytes]) -> None:
        """One uploaded part: a zip (by content) is unpacked, anything else must be an image."""
        head = src.read(4)
        src.seek(0)
        if head == b"PK\x03\x04" or filename.lower().endswith(".zip"):
            self._add_zip(filename, src)
        else:
            self._add(filename, src)

    def _add_zip(self, filename: str, src: IO[bytes]) -> None:
        try:
            zf = zipfile.ZipFile(src)
        except zipfile.BadZipFile as e:
            raise UploadError(415, f"{filename}: not a valid zip file ({e})") from e
        with zf:
            infos = zf.infolist()
            if len(infos) > self.max_zip_entries:
                raise UploadError(413, f"{filename}: more than {self.max_zip_entries} entries")
            for info in infos:  # every entry is checked before anything is extracted
                _check_zip_entry(info)
            declared = sum(i.file_size for i in infos if not _skipped_zip_entry(i))
            if self.budget["used"] + declared > self.limit:
                raise UploadError(
                    413, f"{filename}: uncompressed size {declared} exceeds the limit of {self.limit} bytes"
                )
            for info in infos:
                if _skipped_zip_entry(info):
                    continue
                try:
                    with zf.open(info) as entry:
                        self._add(info.filename, entry)
                except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError) as e:
                    raise UploadError(415, f"{filename}: entry {info.filename!r} unreadable ({e})") from e

    def publish(self, name: str | None, owner: str | None = None) -> dict[str, Any]:
        if not self.files:
            raise UploadError(422, "no photos in the upload (send JPEG/PNG files or one zip of them)")
        meta = {
            "id": self.id,
            "name": (name or f"photoset {self.id[:6]}")[:200],
            "created_ms": now_ms(),
            "files": sorted(self.files, key=lambda f: f["name"]),
            "total_bytes": sum(f["bytes"] for f in self.files),
            "has_cameras": self.has_cameras,
            "owner": owner,
        }
        return self.storage.publish_photoset(self.id, self.tmp, meta)

    def discard(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)
