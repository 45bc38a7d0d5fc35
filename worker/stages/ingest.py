"""ingest: uploaded files → usable RGB photos at the working width, with every rejection named.

A file is rejected (warning logged, `Ingested.rejected` entry, the build goes on) when it is not an
image Pillow can read, is corrupt or truncated, is smaller than `min_side` pixels on either side, or
claims more than `max_megapixels` in its header. The header size is checked *before* decoding, so a
decompression bomb never allocates its pixels. EXIF orientation is applied before anything else.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageOps, UnidentifiedImageError

from worker.artifacts import Ingested, Rejected
from worker.build import BuildError
from worker.pipeline import Stage

log = logging.getLogger(__name__)

MIN_USABLE_PHOTOS = 3


@dataclass(frozen=True)
class Config:
    working_width: int = 768
    """Width (pixels) every photo is resized to (INTER_AREA); narrower photos are never upscaled."""
    min_side: int = 200
    """Photos with a side shorter than this (pixels, after EXIF orientation) are rejected."""
    max_megapixels: float = 40.0
    """Photos whose header claims more pixels than this (millions) are rejected without decoding."""
    formats: tuple[str, ...] = ("JPEG", "PNG")
    """Pillow format names accepted (the file's content decides, not its extension)."""


def load_photo(path: Path, config: Config) -> tuple[NDArray[np.uint8], tuple[int, int]]:
    """Decode one photo → ((H, W, 3) RGB uint8 at the working width, original (width, height)).

    Raises ValueError with a user-facing reason when the file is unusable.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(path)  # reads the header only
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise ValueError(f"image too large (header claims more than {config.max_megapixels:g} Mpx)") from e
    except UnidentifiedImageError as e:
        raise ValueError("not a JPEG or PNG image") from e
    except OSError as e:
        raise ValueError(f"cannot read file ({e})") from e
    with im:
        if im.format not in config.formats:
            raise ValueError(f"unsupported image format {im.format} (accepted: {', '.join(config.formats)})")
        w, h = im.size
        if w * h > config.max_megapixels * 1e6:
            raise ValueError(f"image too large: {w}×{h} is over {config.max_megapixels:g} Mpx")
        if min(w, h) < config.min_side:
            raise ValueError(f"image too small: {w}×{h}, both sides must be at least {config.min_side} px")
        try:
            im.load()
            oriented = ImageOps.exif_transpose(im)
            rgb = np.asarray(oriented.convert("RGB"), dtype=np.uint8)
        except (OSError, SyntaxError, ValueError) as e:  # truncated or corrupt data
            raise ValueError(f"corrupt or truncated image ({e})") from e
    oh, ow = rgb.shape[:2]
    if ow > config.working_width:
        nh = max(1, round(oh * config.working_width / ow))
        rgb = np.asarray(cv2.resize(rgb, (config.working_width, nh), interpolation=cv2.INTER_AREA), np.uint8)
    return np.ascontiguousarray(rgb), (ow, oh)


def run(config: Config, photos: list[Path]) -> Ingested:
    """Load every photo; raise BuildError when fewer than 3 are usable."""
    out = Ingested(names=[], images=[], original_paths=[], original_sizes=[])
    for path in sorted(photos, key=lambda p: p.name):
        try:
            rgb, size = load_photo(path, config)
        except ValueError as e:
            log.warning("rejected %s: %s", path.name, e)
            out.rejected.append(Rejected(file=path.name, reason=str(e)))
            continue
        out.names.append(path.name)
        out.images.append(rgb)
        out.original_paths.append(str(path))
        out.original_sizes.append(size)
    if len(out.names) < MIN_USABLE_PHOTOS:
        detail = "; ".join(f"{r.file}: {r.reason}" for r in out.rejected)
        raise BuildError(f"only {len(out.names)} usable photo(s) of {len(photos)}, at least "
                         f"{MIN_USABLE_PHOTOS} are needed" + (f" (rejected: {detail})" if detail else ""))
    log.info("ingest: %d usable photos, %d rejected", len(out.names), len(out.rejected))
    return out


def stage(config: Config) -> Stage:
    return Stage(name="ingest", config=config, deps=("photos",), run=run, version="1")
