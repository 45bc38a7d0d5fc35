"""The packaged warp dataset: what the worker ships and the renderer loads.

This module owns the in-memory form (below) and the reader/writer (`write_package`, `read_package`).
The on-disk layout is documented in docs/dataset-format.md. The reader checks the format version and
a SHA-256 per file, and refuses a corrupted, truncated or wrong-version package with a
`PackageError` naming the file: nothing is half-loaded.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from proto.cameras import Camera
from proto.manifest import FORMAT_VERSION, MANIFEST_NAME, validate_manifest, write_json_atomic

# sample source codes (PackageImage.sample_source)
SOURCE_SFM, SOURCE_MVS, SOURCE_SYNTH, SOURCE_SKY = 0, 1, 2, 3
# superpixel flags (PackageImage.sp_flags), bit set: TARGET too few reconstructed pixels, FILLED target
# that received synthesized samples, HOLE target left without depth, SKY labelled sky, UNUSABLE no
# sample at all (never drawn)
SP_TARGET, SP_FILLED, SP_HOLE, SP_SKY, SP_UNUSABLE = 1, 2, 4, 8, 16


class PackageError(Exception):
    """A package that cannot be loaded; the message names the offending file."""


@dataclass
class ImageWarp:
    """Per-superpixel warp operators of one image: ragged arrays with offsets, S superpixels.

    Grid of superpixel s: nx·ny vertices (grid_shape[s]), vertex (i, j) — i along x, j along y — has
    index j·nx + i and rest position grid_origin[s] + cell_size·(i, j) pixels; cell (i, j) has the
    triangles (v00, v10, v11) and (v00, v11, v01), v00 = (i, j), v10 = (i+1, j), v11 = (i+1, j+1),
    v01 = (i, j+1), cells in row-major order. The worker computes these (worker.warp_math), the
    renderer applies them: warped vertices = W @ projected samples.
    """

    grid_origin: NDArray[np.float32]
    """(S, 2) top-left vertex (x, y) of each grid, pixels."""
    grid_shape: NDArray[np.int32]
    """(S, 2) vertices (nx, ny) of each grid; 0 for unusable superpixels."""
    cell_size: float
    vertex_offset: NDArray[np.int64]
    """(S+1,) start of each superpixel's vertices in the flat vertex arrays (row-major in the grid)."""
    sample_offset: NDArray[np.int64]
    """(S+1,) start of each superpixel's operator samples in `sample_index`."""
    sample_index: NDArray[np.int32]
    """(Σ n_s,) index into the image's depth samples used by each operator."""
    operator_offset: NDArray[np.int64]
    """(S+1,) start of each superpixel's operator block in `operators`."""
    operators: NDArray[np.complex64]
    """flat; block of superpixel s is (n_v, n_s) row-major: warped vertices = W @ projected samples,
    both as complex x + i·y pixel positions."""
    condition_numbers: NDArray[np.float32]
    """(S,) condition number of each normal matrix (0 for unusable)."""


@dataclass
class PackageImage(ImageWarp):
    """One input photo with everything the renderer needs to warp its superpixels.

    S superpixels, M samples; the warp operators are the inherited ImageWarp fields (their
    `sample_index` indexes the samples below). Pixel coordinates follow proto.cameras (centres at
    integers); depths are camera z in scene units (metres when known).
    """

    name: str
    camera: Camera
    photo: NDArray[np.uint8]
    """(H, W, 3) RGB."""
    labels: NDArray[np.int32]
    """(H, W) superpixel id."""
    sample_xy: NDArray[np.float32]
    """(M, 2) pixel positions of the depth samples."""
    sample_depth: NDArray[np.float32]
    """(M,) z-depth."""
    sample_source: NDArray[np.uint8]
    """(M,) SOURCE_* code."""
    sample_sp: NDArray[np.int32]
    """(M,) superpixel of each sample."""
    sp_flags: NDArray[np.uint8]
    """(S,) SP_* bit set."""
    sp_median_depth: NDArray[np.float32]
    """(S,) median z-depth of the superpixel's samples; 0 when unusable."""
    sp_centroid: NDArray[np.float32]
    """(S, 2) mean pixel position of the superpixel."""
    sp_has_correspondence: NDArray[np.bool_]
    """(S,) true when the superpixel shares a reconstructed point with a superpixel of another image."""

    @property
    def n_superpixels(self) -> int:
        return len(self.sp_flags)


@dataclass
class Package:
    """A loaded packaged warp dataset."""

    root: str
    manifest: dict[str, Any]
    images: list[PackageImage]
    correspondences: NDArray[np.int32]
    """(E, 4) rows (image_a, sp_a, image_b, sp_b), image indices into `images`."""
    points: NDArray[np.float32]
    """(N, 3) reconstructed world points (SfM + MVS, subsampled), for proxies of the baselines."""
    extras: dict[str, NDArray[Any]] = field(default_factory=dict)
    """Optional global arrays, e.g. "proxy_vertices" (V,3) float32 and "proxy_faces" (F,3) int32
    (the Poisson proxy mesh of the `ulr` baseline)."""


# --- on-disk form -----------------------------------------------------------------------------------
# Layout (docs/dataset-format.md, "Package files"): OUT_DIR/manifest.json (the commit point) and one
# data directory OUT_DIR/data-<id>/ holding images/<k>/<array>.npy (+ photo.jpg) and global/<array>.npy.

PACKAGE_DIR_PREFIX = "data-"
STAGING_PREFIX = ".staging-"
PHOTO_FORMATS = ("jpeg", "raw")

# per-image arrays: name → (allowed dtypes, number of dimensions); the first dtype is the one written
IMAGE_ARRAYS: dict[str, tuple[tuple[str, ...], int]] = {
    "labels": (("uint16", "int32"), 2),
    "sample_xy": (("float32",), 2),
    "sample_depth": (("float32",), 1),
    "sample_source": (("uint8",), 1),
    "sample_sp": (("int32",), 1),
    "sp_flags": (("uint8",), 1),
    "sp_median_depth": (("float32",), 1),
    "sp_centroid": (("float32",), 2),
    "sp_has_correspondence": (("bool",), 1),
    "grid_origin": (("float32",), 2),
    "grid_shape": (("int32",), 2),
    "vertex_offset": (("int64",), 1),
    "sample_offset": (("int64",), 1),
    "sample_index": (("int32",), 1),
    "operator_offset": (("int64",), 1),
    "operators": (("complex64",), 1),
    "condition_numbers": (("float32",), 1),
}
GLOBAL_ARRAYS: dict[str, tuple[tuple[str, ...], int]] = {
    "points": (("float32",), 2),
    "correspondences": (("int32",), 2),
}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _npy_bytes(array: NDArray[Any]) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def _encode_photo(photo: NDArray[np.uint8], fmt: str, quality: int) -> tuple[str, bytes]:
    if fmt == "raw":
        return "photo.npy", _npy_bytes(photo)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(photo), "RGB").save(buf, format="JPEG", quality=quality,
                                                             subsampling=0)
    return "photo.jpg", buf.getvalue()


def _image_stats(im: PackageImage) -> dict[str, Any]:
    shape = im.grid_shape.astype(np.int64)
    usable = shape[:, 0] > 0
    cells = np.where(usable, (shape[:, 0] - 1) * (shape[:, 1] - 1), 0)
    flags = im.sp_flags
    return {
        "n_superpixels": int(im.n_superpixels),
        "n_samples": int(len(im.sample_xy)),
        "samples_by_source": {name: int((im.sample_source == code).sum()) for name, code in
                              (("sfm", SOURCE_SFM), ("mvs", SOURCE_MVS), ("synth", SOURCE_SYNTH),
                               ("sky", SOURCE_SKY))},
        "superpixels_by_flag": {name: int(((flags & bit) != 0).sum()) for name, bit in
                                (("target", SP_TARGET), ("filled", SP_FILLED), ("hole", SP_HOLE),
                                 ("sky", SP_SKY), ("unusable", SP_UNUSABLE))},
        "warped_superpixels": int(usable.sum()),
        "triangles": int(2 * cells.sum()),
        "cell_size": float(im.cell_size),
        "worst_condition_number": float(im.condition_numbers.max()) if len(im.condition_numbers) else 0.0,
    }


def package_stats(images: list[PackageImage]) -> dict[str, Any]:
    """Totals the manifest records: depth synthesis outcome (from the flags) and warp conditioning."""
    per = [_image_stats(im) for im in images]
    targets = sum(p["superpixels_by_flag"]["target"] for p in per)
    filled = sum(p["superpixels_by_flag"]["filled"] for p in per)
    return {
        "depth_synthesis": {"targets": targets, "filled": filled,
                            "filled_fraction": filled / targets if targets else 1.0,
                            "holes": sum(p["superpixels_by_flag"]["hole"] for p in per)},
        "warp": {"worst_condition_number": max((p["worst_condition_number"] for p in per), default=0.0),
                 "triangles": sum(p["triangles"] for p in per),
                 "warped_superpixels": sum(p["warped_superpixels"] for p in per),
                 "unusable_superpixels": sum(p["superpixels_by_flag"]["unusable"] for p in per)},
    }


@dataclass
class _StagingDir:
    """A build's data directory while it is written: every file is fsynced and recorded in `files`."""

    path: Path
    data_name: str
    """The name the directory gets once complete (`data-<id>`); file paths are relative to OUT_DIR."""
    files: dict[str, dict[str, Any]] = field(default_factory=dict)
    """The manifest's `files` section: path → {"sha256", "bytes"}, in write order."""

    def put(self, rel: str, data: bytes) -> str:
        """Write `data` to `rel` inside the staging directory; return its path relative to OUT_DIR."""
        path = self.path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        relpath = f"{self.data_name}/{rel}"
        self.files[relpath] = {"sha256": _sha256(data), "bytes": len(data)}
        return relpath


def _check_write_arguments(package: Package, photo_format: str) -> None:
    """ValueError for an unknown photo format or an extra array name that cannot be a file name."""
    if photo_format not in PHOTO_FORMATS:
        raise ValueError(f"photo_format must be one of {PHOTO_FORMATS}, got {photo_format!r}")
    for name in package.extras:
        if not name.isidentifier() or name in GLOBAL_ARRAYS:
            raise ValueError(f"extra array name {name!r} must be an identifier other than "
                             f"{list(GLOBAL_ARRAYS)}")


def _write_image(staging: _StagingDir, k: int, im: PackageImage, photo_format: str,
                 jpeg_quality: int) -> dict[str, Any]:
    """Write the photo and arrays of image `k`; return its entry of the manifest's `package.images`."""
    _check_image(im, f"images[{k}] ({im.name})")
    base = f"images/{k:04d}"
    photo_name, photo_bytes = _encode_photo(im.photo, photo_format, jpeg_quality)
    arrays: dict[str, str] = {"photo": staging.put(f"{base}/{photo_name}", photo_bytes)}
    for name in IMAGE_ARRAYS:
        value = np.asarray(getattr(im, name))
        if name == "labels":
            value = value.astype(np.uint16 if im.n_superpixels < 65536 else np.int32)
        else:
            value = value.astype(IMAGE_ARRAYS[name][0][0], copy=False)
        arrays[name] = staging.put(f"{base}/{name}.npy", _npy_bytes(value))
    image_bytes = sum(staging.files[p]["bytes"] for p in arrays.values())
    return {"name": im.name, "camera": im.camera.to_dict(), "cell_size": float(im.cell_size),
            "photo_format": photo_format, "files": arrays, "bytes": image_bytes, "stats": _image_stats(im)}


def _write_global_arrays(staging: _StagingDir, package: Package) -> tuple[dict[str, str], dict[str, str]]:
    """Write the global and extra arrays; return their manifest entries (name → path) as (global, extras)."""
    points = np.asarray(package.points, np.float32).reshape(-1, 3)
    correspondences = np.asarray(package.correspondences, np.int32).reshape(-1, 4)
    global_files = {
        "points": staging.put("global/points.npy", _npy_bytes(points)),
        "correspondences": staging.put("global/correspondences.npy", _npy_bytes(correspondences)),
    }
    extras = {name: staging.put(f"global/extra_{name}.npy", _npy_bytes(np.asarray(a)))
              for name, a in package.extras.items()}
    return global_files, extras


def _manifest_with_package(manifest: dict[str, Any], staging: _StagingDir,
                           image_entries: list[dict[str, Any]], global_files: dict[str, str],
                           extras: dict[str, str], images: list[PackageImage]) -> dict[str, Any]:
    """A copy of `manifest` with the format version and the `package` and `files` sections."""
    files = staging.files
    doc = dict(manifest)
    doc["format_version"] = FORMAT_VERSION
    doc["package"] = {"dir": staging.data_name, "images": image_entries, "global": global_files,
                      "extras": extras, "bytes": sum(f["bytes"] for f in files.values()),
                      **package_stats(images)}
    doc["files"] = files
    return doc


def _remove_stale_data(out: Path, data_name: str) -> None:
    """Delete every data or staging directory in `out` except `data_name`."""
    for old in out.iterdir():  # earlier builds' data, and staging left by a crashed writer
        stale = old.name.startswith((PACKAGE_DIR_PREFIX, STAGING_PREFIX))
        if old.name != data_name and old.is_dir() and stale:
            shutil.rmtree(old, ignore_errors=True)


def write_package(out_dir: str | os.PathLike[str], package: Package, manifest: dict[str, Any],
                  photo_format: str = "jpeg", jpeg_quality: int = 95) -> dict[str, Any]:
    """Write `package` under OUT_DIR atomically and return the manifest written (a new dict).

    The arrays go to a staging directory inside OUT_DIR, which is renamed to `data-<id>` once complete;
    then OUT_DIR/manifest.json — `manifest` plus the sections `package` and `files` (SHA-256 and size of
    every file) — is written atomically: it is the commit point. Data directories of earlier builds are
    removed afterwards. `package.root` and `package.manifest` are ignored. photo_format "jpeg" (quality
    `jpeg_quality`, no chroma subsampling) or "raw" (.npy).
    """
    _check_write_arguments(package, photo_format)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    token = uuid.uuid4().hex[:12]
    data_name = f"{PACKAGE_DIR_PREFIX}{token}"
    staging = _StagingDir(out / f"{STAGING_PREFIX}{token}", data_name)
    try:
        image_entries = [_write_image(staging, k, im, photo_format, jpeg_quality)
                         for k, im in enumerate(package.images)]
        global_files, extras = _write_global_arrays(staging, package)
        os.replace(staging.path, out / data_name)
    except BaseException:
        shutil.rmtree(staging.path, ignore_errors=True)
        raise

    doc = _manifest_with_package(manifest, staging, image_entries, global_files, extras, package.images)
    try:
        write_json_atomic(doc, str(out / MANIFEST_NAME))
    except BaseException:
        shutil.rmtree(out / data_name, ignore_errors=True)
        raise
    _remove_stale_data(out, data_name)
    return doc


def _check_image(im: PackageImage, what: str) -> None:
    """Structural checks shared by writer and reader; ValueError naming the field."""
    S = len(im.sp_flags)
    M = len(im.sample_xy)
    h, w = im.labels.shape[:2] if im.labels.ndim == 2 else (-1, -1)
    problems = []
    if im.photo.shape != (h, w, 3):
        problems.append(f"photo {im.photo.shape} vs labels {im.labels.shape}")
    if (im.camera.width, im.camera.height) != (w, h):
        problems.append(f"camera size {im.camera.width}×{im.camera.height} vs labels {w}×{h}")
    if im.labels.size and (int(im.labels.min()) < 0 or int(im.labels.max()) >= S):
        problems.append(f"labels outside [0, {S})")
    for name, n in (("sample_depth", M), ("sample_source", M), ("sample_sp", M), ("sp_median_depth", S),
                    ("sp_has_correspondence", S), ("condition_numbers", S), ("vertex_offset", S + 1),
                    ("sample_offset", S + 1), ("operator_offset", S + 1)):
        if len(getattr(im, name)) != n:
            problems.append(f"{name} has length {len(getattr(im, name))}, expected {n}")
    for name, n in (("sample_xy", M), ("sp_centroid", S), ("grid_origin", S), ("grid_shape", S)):
        if getattr(im, name).shape != (n, 2):
            problems.append(f"{name} has shape {getattr(im, name).shape}, expected ({n}, 2)")
    if not problems:
        n_v = im.grid_shape[:, 0].astype(np.int64) * im.grid_shape[:, 1]
        n_s = np.diff(im.sample_offset)
        checks = (("vertex_offset", im.vertex_offset, n_v, None),
                  ("sample_offset", im.sample_offset, None, len(im.sample_index)),
                  ("operator_offset", im.operator_offset, n_v * n_s, len(im.operators)))
        for name, off, sizes, total in checks:
            if off[0] != 0 or np.any(np.diff(off) < 0) or (total is not None and off[-1] != total):
                problems.append(f"{name} is not a valid offset array")
            elif sizes is not None and not np.array_equal(np.diff(off), sizes):
                problems.append(f"{name} does not match the grid shapes / sample counts")
        if len(im.sample_index) and (im.sample_index.min() < 0 or im.sample_index.max() >= M):
            problems.append(f"sample_index outside [0, {M})")
        if len(im.sample_sp) and (im.sample_sp.min() < -1 or im.sample_sp.max() >= S):
            problems.append(f"sample_sp outside [-1, {S})")
    if problems:
        raise ValueError(f"{what}: " + "; ".join(problems))


def _manifest_location(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(package folder, its manifest.json) for a folder or its manifest; PackageError when absent."""
    root = Path(path)
    if root.is_file():
        root = root.parent
    mpath = root / MANIFEST_NAME
    if not mpath.is_file():
        raise PackageError(f"{mpath}: missing — not a package folder (the manifest is written last, so an "
                           "interrupted build has none)")
    return root, mpath


def _read_package_manifest(mpath: Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The manifest at `mpath` and its `package` and `files` sections; PackageError when unusable."""
    try:
        doc = json.loads(mpath.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PackageError(f"{mpath}: unreadable or truncated manifest ({e})") from e
    if not isinstance(doc, dict):
        raise PackageError(f"{mpath}: not a JSON object")
    if doc.get("format_version") != FORMAT_VERSION:
        raise PackageError(f"{mpath}: format_version {doc.get('format_version')!r} is not supported "
                           f"(this reader understands {FORMAT_VERSION})")
    try:
        validate_manifest(doc, str(mpath))
    except ValueError as e:
        raise PackageError(str(e)) from e
    pkg, files = doc.get("package"), doc.get("files")
    if not isinstance(pkg, dict) or not isinstance(files, dict):
        raise PackageError(f"{mpath}: no package section (the build stopped before warp operators?)")
    return doc, pkg, files


@dataclass
class _PackageFiles:
    """Reads the files a manifest lists, checking path, size and (when `verify`) SHA-256."""

    root: Path
    mpath: Path
    files: dict[str, Any]
    verify: bool

    def read_bytes(self, rel: Any) -> bytes:
        """The content of the listed file `rel` (relative to the package folder)."""
        root, mpath, files = self.root, self.mpath, self.files
        if not isinstance(rel, str) or rel not in files:
            raise PackageError(f"{mpath}: file {rel!r} is not listed in 'files'")
        p = (root / rel).resolve()
        if rel.startswith(("/", "\\")) or ".." in Path(rel).parts or root.resolve() not in p.parents:
            raise PackageError(f"{mpath}: file path {rel!r} leaves the package folder")
        try:
            data = p.read_bytes()
        except OSError as e:
            raise PackageError(f"{root / rel}: missing or unreadable ({e.strerror or e})") from e
        entry = files[rel]
        if not isinstance(entry, dict) or len(data) != entry.get("bytes"):
            recorded = entry.get("bytes") if isinstance(entry, dict) else "?"
            raise PackageError(f"{root / rel}: {len(data)} bytes, the manifest records {recorded} "
                               "(truncated or replaced)")
        if self.verify and _sha256(data) != entry.get("sha256"):
            raise PackageError(f"{root / rel}: SHA-256 mismatch (corrupted)")
        return data

    def read_array(self, rel: Any, spec: tuple[tuple[str, ...], int] | None) -> NDArray[Any]:
        """The .npy array in `rel`, checked against `spec` (allowed dtypes, ndim) unless None."""
        data = self.read_bytes(rel)
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise PackageError(f"{self.root / rel}: not a valid .npy array ({e})") from e
        if spec is not None and (arr.dtype.name not in spec[0] or arr.ndim != spec[1]):
            raise PackageError(f"{self.root / rel}: dtype {arr.dtype} ndim {arr.ndim}, expected {spec[0]} "
                               f"ndim {spec[1]}")
        return arr


def _read_image(store: _PackageFiles, k: int, entry: Any, pkg: dict[str, Any]) -> PackageImage:
    """Image `k` of the package from its manifest entry, its arrays checked for consistency."""
    arrays = {name: store.read_array(entry["files"][name], IMAGE_ARRAYS[name]) for name in IMAGE_ARRAYS}
    photo_rel = entry["files"]["photo"]
    photo = _decode_photo(store.read_bytes(photo_rel), str(store.root / photo_rel))
    arrays["labels"] = arrays["labels"].astype(np.int32)
    im = PackageImage(name=str(entry["name"]), camera=Camera.from_dict(entry["camera"]), photo=photo,
                      cell_size=float(entry["cell_size"]), **arrays)
    try:
        _check_image(im, f"images[{k}] ({im.name})")
    except ValueError as e:
        raise PackageError(f"{store.root / pkg['dir']}/images/{k:04d}: inconsistent arrays: {e}") from e
    return im


def _verify_unused_files(store: _PackageFiles, pkg: dict[str, Any]) -> None:
    """Size- and hash-check every listed file the loader did not read, so no corruption goes unseen."""
    used = {r for im_entry in pkg["images"] for r in im_entry["files"].values()}
    used |= set(pkg["global"].values()) | set(pkg.get("extras", {}).values())
    for rel in store.files:
        if rel not in used:
            store.read_bytes(rel)


def read_package(path: str | os.PathLike[str], verify: bool = True) -> Package:
    """Load a package from OUT_DIR (or its manifest.json); raise PackageError naming the bad file.

    Checks the format version, that every file exists with its recorded size, its SHA-256 (when
    `verify`; a flipped byte anywhere is then caught), each array's dtype and shape, and the
    consistency of the offsets. Nothing is returned half-loaded.
    """
    root, mpath = _manifest_location(path)
    doc, pkg, files = _read_package_manifest(mpath)
    store = _PackageFiles(root, mpath, files, verify)
    try:
        images = [_read_image(store, k, entry, pkg) for k, entry in enumerate(pkg["images"])]
        glob = {name: store.read_array(pkg["global"][name], spec) for name, spec in GLOBAL_ARRAYS.items()}
        extras = {name: store.read_array(rel, None) for name, rel in pkg.get("extras", {}).items()}
    except (KeyError, TypeError) as e:
        raise PackageError(f"{mpath}: package section is malformed (missing {e})") from e
    if verify:
        _verify_unused_files(store, pkg)
    corr = glob["correspondences"]
    if corr.shape[1:] != (4,) or glob["points"].shape[1:] != (3,):
        raise PackageError(f"{root / pkg['global']['correspondences']}: expected (E, 4) correspondences and "
                           "(N, 3) points")
    return Package(root=str(root), manifest=doc, images=images, correspondences=corr.astype(np.int32),
                   points=glob["points"], extras=extras)


def _decode_photo(data: bytes, where: str) -> NDArray[np.uint8]:
    if data[:6] == b"\x93NUMPY":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise PackageError(f"{where}: not a valid .npy photo ({e})") from e
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise PackageError(f"{where}: photo must be (H, W, 3) uint8")
        return arr
    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as e:
        raise PackageError(f"{where}: cannot decode the photo ({e})") from e
