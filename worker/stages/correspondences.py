"""correspondences: the superpixel correspondence graph used by blending (thesis §4.5).

Two superpixels of different images correspond when both observe the same reconstructed SfM point:
each observation (Calibration.observations: point index + pixel position per image) falls in one
superpixel; every pair of observations of one point in two different images gives an edge
(image_a, sp_a, image_b, sp_b), image_a < image_b, deduplicated. Vectorised: observations are sorted by
point, and pairs are formed for each offset k within a point's run at once.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from worker.artifacts import Calibration, Correspondences, Superpixels
from worker.pipeline import Stage

log = logging.getLogger(__name__)


@dataclass
class Config:
    min_shared_points: int = 1
    """Keep an edge only when at least this many points are shared by the two superpixels."""


def observation_table(calibration: Calibration, superpixels: Superpixels) -> NDArray[np.int64]:
    """(M, 3) rows (point, image, superpixel) of every observation inside its image, unregistered
    images skipped; an observation's pixel is its position rounded to the nearest pixel centre."""
    rows = []
    for i, (sp, cam) in enumerate(zip(superpixels.images, calibration.cameras, strict=True)):
        if cam is None or i >= len(calibration.observations):
            continue
        pid, xy = calibration.observations[i]
        pid = np.asarray(pid, dtype=np.int64).reshape(-1)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        h, w = sp.labels.shape
        with np.errstate(invalid="ignore"):
            px, py = np.rint(xy[:, 0]), np.rint(xy[:, 1])
            ok = np.isfinite(px) & np.isfinite(py) & (px >= 0) & (px < w) & (py >= 0) & (py < h) & (pid >= 0)
        lab = sp.labels[py[ok].astype(np.int64), px[ok].astype(np.int64)].astype(np.int64)
        rows.append(np.stack([pid[ok], np.full(lab.size, i, np.int64), lab], axis=1))
    if not rows:
        return np.zeros((0, 3), dtype=np.int64)
    return np.unique(np.concatenate(rows), axis=0)  # sorted by point, then image, then superpixel


def correspondence_edges(table: NDArray[np.int64], min_shared_points: int = 1) -> NDArray[np.int32]:
    """(E, 4) edges (image_a, sp_a, image_b, sp_b), image_a < image_b, unique, from (point, image, sp)
    rows sorted by point."""
    if table.shape[0] < 2:
        return np.zeros((0, 4), dtype=np.int32)
    pts = table[:, 0]
    run_start = np.r_[0, np.flatnonzero(pts[1:] != pts[:-1]) + 1]
    run_len = np.diff(np.r_[run_start, pts.size])
    longest = int(run_len.max())
    pairs = []
    for k in range(1, longest):  # rows r and r+k of the same point (runs are at most #images long)
        a = table[:-k]
        b = table[k:]
        same = (a[:, 0] == b[:, 0]) & (a[:, 1] != b[:, 1])
        # rows are sorted by image within a point, so image(a) < image(b) here
        pairs.append(np.concatenate([a[same, 1:], b[same, 1:]], axis=1))
    edges = np.concatenate(pairs) if pairs else np.zeros((0, 4), dtype=np.int64)
    if edges.size == 0:
        return np.zeros((0, 4), dtype=np.int32)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    return uniq[counts >= min_shared_points].astype(np.int32)


def _run(config: Config, calibrate: Calibration, superpixels: Superpixels, **_: Any) -> Correspondences:
    table = observation_table(calibrate, superpixels)
    edges = correspondence_edges(table, config.min_shared_points)
    log.info("correspondences: %d observations → %d superpixel edges", table.shape[0], edges.shape[0])
    return Correspondences(edges=edges)


def stage(config: Config) -> Stage:
    return Stage(name="correspondences", config=config, deps=("calibrate", "superpixels"), run=_run,
                 version="1")
