"""The packaged warp dataset: what the worker ships and the renderer loads.

This module owns the in-memory form (below) and the reader/writer (`write_package`, `read_package`).
The on-disk layout is documented in docs/dataset-format.md. The reader checks the format version and
a SHA-256 per file, and refuses a corrupted, truncated or wrong-version package with a
`PackageError` naming the file: nothing is half-loaded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera

FORMAT_VERSION = 1

# sample source codes (PackageImage.sample_source)
SOURCE_SFM, SOURCE_MVS, SOURCE_SYNTH, SOURCE_SKY = 0, 1, 2, 3
# superpixel flags (PackageImage.sp_flags), bit set
SP_TARGET, SP_FILLED, SP_HOLE, SP_SKY, SP_UNUSABLE = 1, 2, 4, 8, 16


class PackageError(Exception):
    """A package that cannot be loaded; the message names the offending file."""


@dataclass
class PackageImage:
    """One input photo with everything the renderer needs to warp its superpixels.

    S superpixels, M samples. Pixel coordinates follow proto.cameras (centres at integers); depths are
    camera z in scene units (metres when known).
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
    # warp operators (ragged, see worker.artifacts.ImageWarp for the layout)
    grid_origin: NDArray[np.float32]
    grid_shape: NDArray[np.int32]
    cell_size: float
    vertex_offset: NDArray[np.int64]
    sample_offset: NDArray[np.int64]
    sample_index: NDArray[np.int32]
    operator_offset: NDArray[np.int64]
    operators: NDArray[np.complex64]
    condition_numbers: NDArray[np.float32]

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
