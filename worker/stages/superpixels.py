"""superpixels: SLIC oversegmentation (cv2.ximgproc, Lab input) → label map + 4-connected adjacency.

`region_size` 20 gives ~1000 superpixels on a 768×512 photo (768·512 / 20² ≈ 983). Labels are
relabelled to contiguous 0..S−1 after connectivity enforcement (which can leave gaps).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from worker.artifacts import ImageSuperpixels, Ingested, Superpixels
from worker.pipeline import Stage

log = logging.getLogger(__name__)

ALGORITHMS = {"SLIC": 100, "SLICO": 101, "MSLIC": 102}  # cv2.ximgproc.SLIC, SLICO, MSLIC


@dataclass(frozen=True)
class Config:
    region_size: int = 20
    """Average superpixel side (pixels at working resolution)."""
    ruler: float = 10.0
    """SLIC compactness: larger gives more regular, less colour-adherent superpixels."""
    iterations: int = 10
    """SLIC iterations."""
    min_element_percent: int = 25
    """Connectivity enforcement merges pieces smaller than this percentage of the region size²."""
    algorithm: str = "SLIC"
    """SLIC, SLICO or MSLIC (cv2.ximgproc)."""


def relabel_contiguous(labels: NDArray[np.integer]) -> NDArray[np.int32]:
    """Map label values to 0..S−1 in increasing order of their original value."""
    _, inv = np.unique(labels, return_inverse=True)
    return inv.reshape(labels.shape).astype(np.int32)


def adjacency(labels: NDArray[np.int32]) -> NDArray[np.int32]:
    """(E, 2) unique pairs i < j of labels that touch 4-connectedly, sorted."""
    a = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()]).astype(np.int64)
    b = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()]).astype(np.int64)
    diff = a != b
    lo, hi = np.minimum(a[diff], b[diff]), np.maximum(a[diff], b[diff])
    n = int(labels.max()) + 1 if labels.size else 0
    codes = np.unique(lo * max(n, 1) + hi)
    return np.column_stack([codes // max(n, 1), codes % max(n, 1)]).astype(np.int32).reshape(-1, 2)


def segment(rgb: NDArray[np.uint8], config: Config) -> ImageSuperpixels:
    """SLIC superpixels of one (H, W, 3) RGB image."""
    if config.algorithm not in ALGORITHMS:
        raise ValueError(f"superpixels.algorithm must be one of {sorted(ALGORITHMS)}, "
                         f"got {config.algorithm!r}")
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)
    slic = cv2.ximgproc.createSuperpixelSLIC(lab, algorithm=ALGORITHMS[config.algorithm],
                                             region_size=config.region_size, ruler=config.ruler)
    slic.iterate(config.iterations)
    slic.enforceLabelConnectivity(config.min_element_percent)
    labels = relabel_contiguous(np.asarray(slic.getLabels(), dtype=np.int32))
    return ImageSuperpixels(labels=labels, adjacency=adjacency(labels))


def image_superpixels(config: Config, i: int, ingest: Ingested) -> ImageSuperpixels:
    """Per-image part: superpixels of image i (all images, registered or not)."""
    sp = segment(ingest.images[i], config)
    log.info("superpixels: %s: %d superpixels, %d adjacencies", ingest.names[i], sp.count, len(sp.adjacency))
    return sp


def merge(config: Config, parts: list[ImageSuperpixels], ingest: Ingested) -> Superpixels:
    return Superpixels(images=list(parts))


def _count(ingest: Ingested) -> int:
    return len(ingest.names)


def stage(config: Config) -> Stage:
    return Stage(name="superpixels", config=config, deps=("ingest",), per_image=image_superpixels,
                 merge=merge, count=_count, version="1")
