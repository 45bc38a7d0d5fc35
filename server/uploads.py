"""Photo uploads: multipart photos or one zip, streamed straight into staging, checked, published atomically.

Refusals raise `UploadError(status, detail)` and leave nothing in storage: files are written to a
hidden staging folder under the storage root, which is renamed into place only when every file passed.

The multipart body is parsed as it arrives (`MultipartUpload`, python-multipart's streaming parser):
each file part is written directly into the staging folder, nothing is spooled to the system temp
folder. A zip part lands there too, is unpacked, and is deleted before the photoset is published.

Checks: total request size (Content-Length up front, then counted while reading), number of files,
zip entries (``..``, absolute paths, drive letters and symlinks refuse the whole upload; ``__MACOSX/``
and hidden files are skipped; before anything is extracted the declared uncompressed sizes must fit
what is left of the size limit and no entry may inflate more than `max_zip_ratio`:1; while extracting
the actual bytes are counted against the same limits, since a zip can lie about its sizes), each
file's content (JPEG or PNG by its header, not its extension, at most `max_image_pixels` pixels;
``cameras.json`` is accepted as known cameras, nested at most `MAX_JSON_DEPTH` levels). Image headers
only are read: no pixels are decoded here.
"""

from __future__ import annotations

import json
import logging
import shutil
import stat
import zipfile
import zlib
from pathlib import Path, PurePosixPath
from typing import IO, Any

from PIL import Image, UnidentifiedImageError
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header

from proto.messages import MAX_JSON_DEPTH, json_depth
from server.ids import now_ms
from server.storage import Storage

log = logging.getLogger(__name__)

IMAGE_FORMATS = ("JPEG", "PNG")
CAMERAS_FILE = "cameras.json"
MAX_CAMERAS_BYTES = 16 * 1024 * 1024
CHUNK = 1024 * 1024
RATIO_EXEMPT_BYTES = CHUNK
"""Zip entries this small are exempt from the compression-ratio cap: at most 1 MiB each (and their
declared total within the size limit), they cannot be a bomb whatever their ratio, while small
repetitive files (JSON, text) can compress beyond it."""
MAX_FORM_FIELDS = 20
MAX_FIELD_BYTES = 64 * 1024
_SNIFF_BYTES = 8
_MAGIC = (b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n")  # JPEG SOI, PNG signature
_ZIP_MAGIC = b"PK\x03\x04"
_ZIP_ERRORS = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    EOFError,
    NotImplementedError,
    RuntimeError,
    zlib.error,
)
"""What reading a corrupt, encrypted or unsupported zip entry raises."""


class UploadError(Exception):
    """A refused upload: HTTP `status` and a `detail` the user can act on."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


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


def _describe_image(path: Path, original: str, max_pixels: int | None) -> dict[str, Any]:
    """Header-only check: JPEG/PNG (UploadError 415 otherwise), at most `max_pixels` (413); its size."""
    try:
        with Image.open(path) as im:
            fmt, (w, h) = im.format, im.size
    except Image.DecompressionBombError as e:  # Pillow's own ceiling, far above any sane max_pixels
        raise UploadError(413, f"{original}: too many pixels ({e})") from e
    except (UnidentifiedImageError, OSError) as e:
        raise UploadError(415, f"{original}: not a JPEG or PNG image ({type(e).__name__})") from e
    if fmt not in IMAGE_FORMATS:
        raise UploadError(415, f"{original}: unsupported image format {fmt} (accepted: JPEG, PNG)")
    if max_pixels is not None and w * h > max_pixels:
        raise UploadError(
            413,
            f"{original}: {w}×{h} is {w * h} pixels, over the limit of {max_pixels} "
            f"({max_pixels / 1e6:g} megapixels)",
        )
    return {"name": path.name, "bytes": path.stat().st_size, "width": int(w), "height": int(h), "format": fmt}


def _check_cameras(path: Path) -> None:
    if path.stat().st_size > MAX_CAMERAS_BYTES:
        raise UploadError(413, f"{CAMERAS_FILE} larger than {MAX_CAMERAS_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8")
        depth = json_depth(text)  # before json.loads, whose recursion a deep document would exhaust
        if depth > MAX_JSON_DEPTH:
            raise UploadError(
                422,
                f"{CAMERAS_FILE}: nested {depth} levels deep; "
                f"at most {MAX_JSON_DEPTH} levels of arrays/objects",
            )
        doc = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UploadError(422, f"{CAMERAS_FILE}: not valid JSON ({e})") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise UploadError(422, f"{CAMERAS_FILE}: expected an object with an 'images' list")


class FilePart:
    """One uploaded file being written into staging; its first bytes decide what it is (`PhotosetWriter`)."""

    def __init__(self, filename: str) -> None:
        self.filename = filename
        self.head = b""
        self.path: Path | None = None
        self.out: IO[bytes] | None = None
        self.is_zip = False


class PhotosetWriter:
    """Collects the files of one upload in a staging folder; `publish` makes them visible at once.

    Files arrive as parts (`begin_part`, `write_part`…, `end_part`, or `add_file` for a file object),
    written straight into the staging folder. `limit` bounds the bytes written (photos, cameras.json and
    unpacked zip entries); `max_zip_ratio` the inflation of one zip entry; `max_image_pixels` each photo
    (None: no cap, for trusted local files).
    """

    def __init__(
        self,
        storage: Storage,
        limit: int,
        max_files: int,
        max_zip_entries: int,
        *,
        max_zip_ratio: float | None = None,
        max_image_pixels: int | None = None,
    ) -> None:
        self.storage = storage
        self.limit = limit
        self.max_files = max_files
        self.max_zip_entries = max_zip_entries
        self.max_zip_ratio = max_zip_ratio
        self.max_image_pixels = max_image_pixels
        self.id, self.tmp = storage.photoset_staging()
        self.files: list[dict[str, Any]] = []
        self.names: set[str] = set()
        self.has_cameras = False
        self.used = 0
        """Bytes written so far (photos, cameras.json, unpacked zip entries), at most `limit`."""
        self._zips = 0
        self._open: FilePart | None = None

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

    def _count(self, n: int) -> None:
        """Charge `n` more bytes to the upload; UploadError(413) before they would pass the limit."""
        if self.used + n > self.limit:
            raise UploadError(413, f"upload exceeds the limit of {self.limit} bytes (uncompressed)")
        self.used += n

    def copy_counted(self, src: IO[bytes], dst: Path, declared: int | None = None) -> None:
        """Copy `src` to `dst` in chunks, each charged to the limit before it is written; UploadError(413)
        as soon as more than `declared` bytes come out (a zip entry larger than its header says)."""
        n = 0
        with open(dst, "wb") as out:
            while chunk := src.read(CHUNK):
                n += len(chunk)
                if declared is not None and n > declared:
                    raise UploadError(
                        413, f"{dst.name}: inflates beyond its declared {declared} bytes; refused"
                    )
                self._count(len(chunk))
                out.write(chunk)

    def _finish(self, dst: Path, original: str) -> None:
        """Check a file that has landed in staging."""
        if dst == self.tmp / CAMERAS_FILE:
            _check_cameras(dst)
            self.has_cameras = True
        else:
            self.files.append(_describe_image(dst, original, self.max_image_pixels))

    # ------------------------------------------------------------------------------ parts
    def begin_part(self, filename: str) -> FilePart:
        """Start an uploaded file; nothing is written until its first bytes say what it is."""
        part = FilePart(filename)
        self._open = part
        return part

    def _open_part(self, part: FilePart) -> IO[bytes]:
        """Decide by the first bytes: a zip (by content or extension) lands as a hidden archive to unpack,
        anything else must be cameras.json or start like a JPEG/PNG (refused at once otherwise)."""
        if part.head.startswith(_ZIP_MAGIC) or part.filename.lower().endswith(".zip"):
            part.is_zip = True
            self._zips += 1
            part.path = self.tmp / f".archive-{self._zips}.zip"
        else:
            part.path = self._target(part.filename)
            if part.path.parent != self.tmp and not part.head.startswith(_MAGIC):
                raise UploadError(415, f"{part.filename}: not a JPEG or PNG image (by its content)")
        part.out = open(part.path, "wb")
        self._write(part, part.head)
        return part.out

    def _write(self, part: FilePart, data: bytes) -> None:
        assert part.out is not None
        if not part.is_zip:  # an archive counts as request bytes; its entries are charged when unpacked
            self._count(len(data))
        part.out.write(data)

    def write_part(self, part: FilePart, data: bytes) -> None:
        """The next bytes of an uploaded file."""
        if part.out is None:
            part.head += data
            if len(part.head) >= _SNIFF_BYTES:
                self._open_part(part)
        else:
            self._write(part, data)

    def end_part(self, part: FilePart) -> None:
        """The file is complete: check it (a zip is unpacked, then deleted)."""
        out = part.out if part.out is not None else self._open_part(part)
        out.close()
        self._open = None
        assert part.path is not None
        if part.is_zip:
            self._add_zip(part.filename, part.path)
            part.path.unlink()
        else:
            self._finish(part.path, part.filename)

    def add_file(self, filename: str, src: IO[bytes]) -> None:
        """One file from a file object: a zip (by content) is unpacked, anything else must be an image."""
        part = self.begin_part(filename)
        while chunk := src.read(CHUNK):
            self.write_part(part, chunk)
        self.end_part(part)

    # ------------------------------------------------------------------------------ zips
    def _check_zip_sizes(self, filename: str, infos: list[zipfile.ZipInfo]) -> None:
        """Before extracting: the declared sizes fit what is left of the limit, no entry is a bomb."""
        left = self.limit - self.used
        declared = sum(i.file_size for i in infos)
        if declared > left:
            raise UploadError(
                413,
                f"{filename}: uncompressed size {declared} bytes exceeds the {left} bytes left of the "
                f"upload limit of {self.limit} bytes",
            )
        for i in infos:
            ratio = i.file_size / max(i.compress_size, 1)
            if (
                self.max_zip_ratio is not None
                and i.file_size > RATIO_EXEMPT_BYTES
                and ratio > self.max_zip_ratio
            ):
                raise UploadError(
                    413,
                    f"{filename}: entry {i.filename!r} inflates {ratio:.0f}:1 ({i.compress_size} bytes to "
                    f"{i.file_size} uncompressed), over the limit of {self.max_zip_ratio:g}:1; refused",
                )

    def _add_zip(self, filename: str, archive: Path) -> None:
        try:
            zf = zipfile.ZipFile(archive)
        except zipfile.BadZipFile as e:
            raise UploadError(415, f"{filename}: not a valid zip file ({e})") from e
        with zf:
            infos = zf.infolist()
            if len(infos) > self.max_zip_entries:
                raise UploadError(413, f"{filename}: more than {self.max_zip_entries} entries")
            for info in infos:  # every entry is checked before anything is extracted
                _check_zip_entry(info)
            kept = [i for i in infos if not _skipped_zip_entry(i)]
            self._check_zip_sizes(filename, kept)
            for info in kept:
                try:
                    with zf.open(info) as entry:
                        dst = self._target(info.filename)
                        self.copy_counted(entry, dst, declared=info.file_size)
                except _ZIP_ERRORS as e:
                    raise UploadError(415, f"{filename}: entry {info.filename!r} unreadable ({e})") from e
                self._finish(dst, info.filename)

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
        """Remove the staging folder and everything in it (a part being written included)."""
        if self._open is not None and self._open.out is not None:
            self._open.out.close()
        shutil.rmtree(self.tmp, ignore_errors=True)


class MultipartUpload:
    """A ``multipart/form-data`` upload body parsed as it arrives: `feed` each chunk, then `finish`.

    Every ``files`` part goes straight into the writer's staging folder (python-multipart's streaming
    parser, no temporary files); the ``name`` field is kept in memory (at most `MAX_FIELD_BYTES`);
    other fields and file parts under other names are ignored. Refusals raise UploadError: a malformed
    body 400, more than ``max_files`` files 413, a body that is not multipart or has no ``files`` 422.
    """

    def __init__(self, writer: PhotosetWriter, content_type: str) -> None:
        kind, params = parse_options_header(content_type)
        if kind != b"multipart/form-data":
            got = kind.decode("latin-1") or "no Content-Type"
            raise UploadError(
                422, f"no 'files' parts in the multipart body (expected multipart/form-data, got {got})"
            )
        boundary = params.get(b"boundary")
        if not boundary:
            raise UploadError(400, "malformed multipart body: no boundary in its Content-Type")
        self.writer = writer
        self.name: str | None = None
        """The ``name`` field, once its part has ended."""
        self.files = 0
        self._file_parts = 0
        self._fields = 0
        self._header = [b"", b""]
        self._disposition = b""
        self._part: FilePart | None = None
        self._field: bytearray | None = None
        self._field_name = ""
        self._ended = False
        try:
            self._parser = MultipartParser(
                boundary,
                {
                    "on_part_begin": self._on_part_begin,
                    "on_header_field": self._on_header_field,
                    "on_header_value": self._on_header_value,
                    "on_header_end": self._on_header_end,
                    "on_headers_finished": self._on_headers_finished,
                    "on_part_data": self._on_part_data,
                    "on_part_end": self._on_part_end,
                    "on_end": self._on_end,
                },
            )
        except FormParserError as e:
            raise UploadError(400, f"malformed multipart body: {e}") from e

    def feed(self, data: bytes) -> None:
        """The next bytes of the body (blocking file I/O: call it off the event loop)."""
        try:
            self._parser.write(data)
        except FormParserError as e:
            raise UploadError(400, f"malformed multipart body: {e}") from e

    def finish(self) -> None:
        """The body has ended: it must have closed its last part and sent ``files``."""
        self._parser.finalize()  # python-multipart does not check that the body was complete: on_end does
        if not self._ended:
            raise UploadError(400, "malformed multipart body: it ends before its closing boundary")
        if self.files == 0:
            raise UploadError(422, "no 'files' parts in the multipart body")

    # python-multipart callbacks (data callbacks get a buffer and the slice that is theirs)
    def _on_part_begin(self) -> None:
        self._disposition = b""
        self._part = None
        self._field = None

    def _on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header[0] += data[start:end]

    def _on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header[1] += data[start:end]

    def _on_header_end(self) -> None:
        if self._header[0].strip().lower() == b"content-disposition":
            self._disposition = self._header[1]
        self._header = [b"", b""]

    def _on_headers_finished(self) -> None:
        _, options = parse_options_header(self._disposition)
        if b"name" not in options:
            raise UploadError(400, "malformed multipart body: a part without a Content-Disposition name")
        field = options[b"name"].decode("utf-8", "replace")
        if b"filename" in options:
            self._file_parts += 1
            if self._file_parts > self.writer.max_files + 1:  # + 1: cameras.json
                raise UploadError(413, f"more than {self.writer.max_files} files")
            if field == "files":
                self.files += 1
                self._part = self.writer.begin_part(
                    options[b"filename"].decode("utf-8", "replace") or "upload"
                )
        else:
            self._fields += 1
            if self._fields > MAX_FORM_FIELDS:
                raise UploadError(400, f"malformed multipart body: more than {MAX_FORM_FIELDS} form fields")
            self._field_name, self._field = field, bytearray()

    def _on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._part is not None:
            self.writer.write_part(self._part, data[start:end])
        elif self._field is not None:
            self._field += data[start:end]
            if len(self._field) > MAX_FIELD_BYTES:
                raise UploadError(400, f"form field {self._field_name!r} larger than {MAX_FIELD_BYTES} bytes")

    def _on_part_end(self) -> None:
        if self._part is not None:
            self.writer.end_part(self._part)
            self._part = None
        elif self._field is not None and self._field_name == "name":
            self.name = self._field.decode("utf-8", "replace")

    def _on_end(self) -> None:
        self._ended = True
