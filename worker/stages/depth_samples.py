"""depth_samples: SfM points and MVS depth → per-image depth samples (pixel, z-depth, source, point id).

SfM samples: every sparse point projecting inside the image in front of the camera that is either
observed in the image (a verified feature track: visible by construction) or agrees with the image's
own MVS depth there within `visibility_tol` (relative) — the depth-consistency visibility test.
Points hidden behind the MVS surface, or in front of it, are left out.

MVS samples: the image's own semi-dense depth map (visible by construction), subsampled to at most one
sample per `mvs_stride`×`mvs_stride` pixel block (the valid pixel nearest the block centre). The
default 2×2 is exactly one sample per independent plane-sweep estimate (densify computes its cost at
half resolution and upsamples by nearest neighbour), so nothing is duplicated and nothing is lost; a
textured 768×512 façade photo gets ~50–80k samples, i.e. at most ~100 per ~400-pixel superpixel —
the tens the per-superpixel warp and depth statistics need, not thousands. Use 3 or 4 to thin more.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from worker.artifacts import (
    SOURCE_MVS,
    SOURCE_SFM,
    Calibration,
    DenseDepth,
    DepthSamples,
    ImageSamples,
    Ingested,
)
from worker.pipeline import Stage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    mvs_stride: int = 2
    """MVS subsampling: at most one sample per stride×stride pixel block (1 = every MVS pixel)."""
    visibility_tol: float = 0.02
    """Unobserved SfM points are kept when within this relative depth of the MVS depth at their pixel."""


def empty_samples() -> ImageSamples:
    return ImageSamples(xy=np.zeros((0, 2), np.float32), depth=np.zeros(0, np.float32),
                        source=np.zeros(0, np.uint8), point_id=np.zeros(0, np.int64))


def subsample_depth(depth: NDArray[np.float32], stride: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(ys, xs) of at most one valid pixel (depth > 0) per stride×stride block, nearest its centre."""
    H, W = depth.shape
    if stride <= 1:
        ys, xs = np.nonzero(depth > 0)
        return ys.astype(np.int64), xs.astype(np.int64)
    Hb, Wb = -(-H // stride), -(-W // stride)
    padded = np.zeros((Hb * stride, Wb * stride), np.float32)
    padded[:H, :W] = depth
    blocks = padded.reshape(Hb, stride, Wb, stride).transpose(0, 2, 1, 3).reshape(Hb, Wb, stride * stride)
    oy, ox = np.divmod(np.arange(stride * stride), stride)
    c = (stride - 1) / 2
    # rank of each in-block position by distance to the centre; invalid pixels rank last
    dist = (oy - c) ** 2 + (ox - c) ** 2
    rank = np.where(blocks > 0, dist[None, None, :], np.inf)
    best = np.argmin(rank, axis=2)
    has = np.isfinite(np.take_along_axis(rank, best[..., None], 2)[..., 0])
    by, bx = np.nonzero(has)
    pos = best[by, bx]
    return (by * stride + oy[pos]).astype(np.int64), (bx * stride + ox[pos]).astype(np.int64)


def image_samples(config: Config, i: int, ingest: Ingested, calibrate: Calibration,
                  densify: DenseDepth) -> ImageSamples:
    """Per-image part: the SfM and MVS samples of image i (empty when unregistered)."""
    cam = calibrate.cameras[i]
    if cam is None:
        return empty_samples()
    H, W = ingest.images[i].shape[:2]
    dmap = densify.depth[i]
    if dmap is None:
        dmap = np.zeros((H, W), np.float32)

    uv, z = cam.project(calibrate.points) if len(calibrate.points) else (np.zeros((0, 2)), np.zeros(0))
    ok = np.isfinite(uv).all(1) & (z > 0)
    uvr = np.rint(np.nan_to_num(uv, nan=-1.0)).astype(np.int64)
    ok &= (uvr[:, 0] >= 0) & (uvr[:, 0] < W) & (uvr[:, 1] >= 0) & (uvr[:, 1] < H)
    observed = np.zeros(len(calibrate.points), bool)
    observed[calibrate.observations[i][0]] = True
    d_at = np.zeros(len(calibrate.points), np.float32)
    d_at[ok] = dmap[uvr[ok, 1], uvr[ok, 0]]
    agrees = (d_at > 0) & (np.abs(z - d_at) <= config.visibility_tol * np.maximum(d_at, 1e-12))
    sfm = np.nonzero(ok & (observed | agrees))[0]

    ys, xs = subsample_depth(dmap, config.mvs_stride)
    n_s, n_m = len(sfm), len(ys)
    xy = np.concatenate([uv[sfm], np.column_stack([xs, ys])]).astype(np.float32).reshape(-1, 2)
    depth = np.concatenate([z[sfm], dmap[ys, xs]]).astype(np.float32)
    source = np.concatenate([np.full(n_s, SOURCE_SFM, np.uint8), np.full(n_m, SOURCE_MVS, np.uint8)])
    point_id = np.concatenate([sfm.astype(np.int64), np.full(n_m, -1, np.int64)])
    return ImageSamples(xy=xy, depth=depth, source=source, point_id=point_id)


def merge(config: Config, parts: list[ImageSamples], ingest: Ingested, calibrate: Calibration,
          densify: DenseDepth) -> DepthSamples:
    for name, s in zip(ingest.names, parts, strict=True):
        log.info("depth_samples: %s: %d SfM + %d MVS", name, int((s.source == SOURCE_SFM).sum()),
                 int((s.source == SOURCE_MVS).sum()))
    return DepthSamples(images=list(parts))


def _count(ingest: Ingested, calibrate: Calibration, densify: DenseDepth) -> int:
    return len(ingest.names)


def stage(config: Config) -> Stage:
    return Stage(name="depth_samples", config=config, deps=("ingest", "calibrate", "densify"),
                 per_image=image_samples, merge=merge, count=_count, version="1")
