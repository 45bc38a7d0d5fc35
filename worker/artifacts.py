"""What each preprocessing stage hands to the next (the in-memory contract between stages).

Per-image lists are indexed like `Ingested.names`. Pixel coordinates follow proto.cameras conventions
(centres at integers); depths are z in the camera frame, metres (or SfM units when scale is unknown).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera

# Sample sources, superpixel flags and the warp-operator layout are part of the package format:
# defined once, in proto.package.
from proto.package import (  # noqa: F401  (re-exported for the stages)
    SOURCE_MVS,
    SOURCE_SFM,
    SOURCE_SKY,
    SOURCE_SYNTH,
    SP_FILLED,
    SP_HOLE,
    SP_SKY,
    SP_TARGET,
    SP_UNUSABLE,
    ImageWarp,
)


@dataclass
class Rejected:
    file: str
    reason: str


@dataclass
class Ingested:
    """ingest → the usable photos at working resolution."""

    names: list[str]
    """File names as uploaded (e.g. "0003.jpg"), in processing order (sorted)."""
    images: list[NDArray[np.uint8]]
    """(H, W, 3) RGB at the working width, EXIF orientation applied."""
    original_paths: list[str]
    original_sizes: list[tuple[int, int]]
    """(width, height) of each original after EXIF orientation."""
    rejected: list[Rejected] = field(default_factory=list)


@dataclass
class Calibration:
    """calibrate → cameras (None where unregistered) and the sparse cloud with its observations."""

    cameras: list[Camera | None]
    """Per ingested image, at working resolution."""
    points: NDArray[np.float64]
    """(N, 3) world points."""
    colors: NDArray[np.uint8]
    """(N, 3) RGB."""
    observations: list[tuple[NDArray[np.int64], NDArray[np.float64]]]
    """Per image: (point indices (M,), observed pixel positions (M, 2))."""
    mode: str = "sfm"
    """"sfm" (pycolmap mapping) or "known" (cameras given; triangulation only)."""
    warnings: list[str] = field(default_factory=list)
    reprojection_error_px: float = float("nan")


@dataclass
class DenseDepth:
    """densify → a semi-dense depth map per image (0 where not confident)."""

    depth: list[NDArray[np.float32] | None]
    """(H, W) z-depth at working resolution; 0 = no estimate; None for unregistered images."""
    method: str = "plane_sweep"


@dataclass
class ImageSamples:
    """Depth samples of one image."""

    xy: NDArray[np.float32]
    """(M, 2) pixel positions."""
    depth: NDArray[np.float32]
    """(M,) z-depth."""
    source: NDArray[np.uint8]
    """(M,) SOURCE_SFM | SOURCE_MVS (later stages add SOURCE_SYNTH, SOURCE_SKY)."""
    point_id: NDArray[np.int64]
    """(M,) index into Calibration.points for SfM samples, −1 otherwise."""


@dataclass
class DepthSamples:
    """depth_samples → per image samples (empty arrays for unregistered images)."""

    images: list[ImageSamples]


@dataclass
class ImageSuperpixels:
    labels: NDArray[np.int32]
    """(H, W) superpixel id in [0, S)."""
    adjacency: NDArray[np.int32]
    """(E, 2) pairs i < j of 4-connected neighbouring superpixels, unique."""

    @property
    def count(self) -> int:
        return int(self.labels.max()) + 1 if self.labels.size else 0


@dataclass
class Superpixels:
    """superpixels → label map and adjacency per image."""

    images: list[ImageSuperpixels]


# --- after superpixels (the SP_* flags are explained in proto.package) ---------------------------


@dataclass
class ImageSynthesis:
    sp_flags: NDArray[np.uint8]
    """(S,) bit set of SP_* flags."""
    samples: ImageSamples
    """All samples of the image after synthesis (reconstructed + sky + synthesized)."""
    sky_mask: NDArray[np.bool_] | None = None
    """(H, W) sky pixels when the sky stage ran."""


@dataclass
class SkyResult:
    """sky → per image whether it ran and why, and the sky mask."""

    ran: list[bool]
    reason: list[str]
    masks: list[NDArray[np.bool_] | None]
    sky_depth: list[float]


@dataclass
class Synthesis:
    """depth_synthesis → samples with synthesized ones, and per-superpixel flags, per image."""

    images: list[ImageSynthesis]
    stats: dict[str, float] = field(default_factory=dict)


@dataclass
class Correspondences:
    """correspondences → edges between superpixels of different images sharing a 3D point."""

    edges: NDArray[np.int32]
    """(E, 4) rows (image_a, sp_a, image_b, sp_b) with image_a < image_b, unique."""


@dataclass
class Warps:
    """warp_operators → the warp operators of every image (all superpixels unusable when unregistered)."""

    images: list[ImageWarp]
    """Per ingested image; `sample_index` indexes ImageSynthesis.samples of the same image."""
    stats: dict[str, float] = field(default_factory=dict)
    """Totals over the images (usable, borrowed, worst_condition_number, triangles…) for the
    manifest's `warp_stats`."""
