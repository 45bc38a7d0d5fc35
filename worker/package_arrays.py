"""Stage results → proto.package.Package (what `write_package` puts on disk) and the manifest sections
that describe it (effects, depth synthesis and warp statistics).

Only registered images go into the package (an unregistered photo has nothing to warp); image indices
in the package's correspondences are package indices. Superpixels without a warp operator get
SP_UNUSABLE in `sp_flags` whatever the upstream flags said, so the renderer can trust the flag.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proto.package import SP_UNUSABLE, Package, PackageImage
from worker import grouping
from worker.artifacts import SOURCE_MVS, Correspondences, ImageWarp, Synthesis, Warps
from worker.warp_math import assign_samples

log = logging.getLogger(__name__)

DEFAULT_MAX_POINTS = 200_000
"""Cap on the global point cloud (SfM points first, then MVS samples, uniformly subsampled)."""


def group_median(groups: NDArray[np.int64], values: NDArray[np.floating], count: int) -> NDArray[np.float32]:
    """Median of `values` per group id in [0, count) (ids < 0 ignored); 0 for empty groups."""
    ok = groups >= 0
    med = grouping.group_median(groups[ok], np.asarray(values, np.float64)[ok], count)
    return np.where(np.isnan(med), 0.0, med).astype(np.float32)


def superpixel_centroids(labels: NDArray[np.integer], count: int) -> NDArray[np.float32]:
    """(S, 2) mean pixel position (x, y) of each superpixel; (0, 0) for absent labels."""
    h, w = labels.shape
    flat = np.asarray(labels, np.int64).ravel()
    n = np.maximum(np.bincount(flat, minlength=count), 1)
    xs = np.tile(np.arange(w, dtype=np.float64), h)
    ys = np.repeat(np.arange(h, dtype=np.float64), w)
    cx, cy = np.bincount(flat, xs, count) / n, np.bincount(flat, ys, count) / n
    return np.column_stack([cx, cy]).astype(np.float32)


def package_image(name: str, camera: Any, photo: NDArray[np.uint8], labels: NDArray[np.integer],
                  synthesis_flags: NDArray[np.uint8], samples: Any, warp: ImageWarp,
                  has_correspondence: NDArray[np.bool_]) -> PackageImage:
    """One PackageImage from the stage outputs of one registered image."""
    S = len(synthesis_flags)
    xy = np.asarray(samples.xy, np.float32).reshape(-1, 2)
    sample_sp = assign_samples(labels, xy)
    flags = np.asarray(synthesis_flags, np.uint8).copy()
    unusable = warp.grid_shape[:, 0] == 0
    flags[unusable] |= SP_UNUSABLE
    median = group_median(sample_sp, samples.depth, S)
    median[unusable] = 0.0
    return PackageImage(
        name=name, camera=camera, photo=np.ascontiguousarray(photo, np.uint8),
        labels=np.asarray(labels, np.int32), sample_xy=xy,
        sample_depth=np.asarray(samples.depth, np.float32),
        sample_source=np.asarray(samples.source, np.uint8),
        sample_sp=sample_sp.astype(np.int32), sp_flags=flags, sp_median_depth=median,
        sp_centroid=superpixel_centroids(labels, S), sp_has_correspondence=has_correspondence,
        grid_origin=warp.grid_origin, grid_shape=warp.grid_shape, cell_size=warp.cell_size,
        vertex_offset=warp.vertex_offset, sample_offset=warp.sample_offset, sample_index=warp.sample_index,
        operator_offset=warp.operator_offset, operators=warp.operators,
        condition_numbers=warp.condition_numbers)


def global_points(results: dict[str, Any], max_points: int = DEFAULT_MAX_POINTS,
                  seed: int = 0) -> NDArray[np.float32]:
    """SfM points plus back-projected MVS samples of registered images, at most `max_points`."""
    calib = results["calibrate"]
    sfm = np.asarray(calib.points, np.float64).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    if len(sfm) >= max_points:
        return sfm[np.sort(rng.choice(len(sfm), max_points, replace=False))].astype(np.float32)
    mvs = []
    samples = results.get("depth_samples")
    if samples is not None:
        for cam, s in zip(calib.cameras, samples.images, strict=True):
            keep = np.asarray(s.source) == SOURCE_MVS
            if cam is not None and keep.any():
                mvs.append(cam.backproject(np.asarray(s.xy, np.float64)[keep], np.asarray(s.depth)[keep]))
    dense = np.vstack(mvs) if mvs else np.zeros((0, 3))
    room = max_points - len(sfm)
    if len(dense) > room:
        dense = dense[np.sort(rng.choice(len(dense), room, replace=False))]
    pts = np.vstack([sfm, dense])
    return pts[np.all(np.isfinite(pts), axis=1)].astype(np.float32)


def build_package(results: dict[str, Any], max_points: int = DEFAULT_MAX_POINTS) -> Package:
    """The Package of a build whose results include "warp_operators" (and everything before it)."""
    ingest, calib = results["ingest"], results["calibrate"]
    synthesis: Synthesis = results["depth_synthesis"]
    warps: Warps = results["warp_operators"]
    sps = results["superpixels"]
    corr: Correspondences | None = results.get("correspondences")
    edges = np.zeros((0, 4), np.int64)
    if corr is not None:
        edges = np.asarray(corr.edges, np.int64).reshape(-1, 4)
    registered = [i for i, c in enumerate(calib.cameras) if c is not None]
    to_package = np.full(len(ingest.names), -1, np.int64)
    to_package[registered] = np.arange(len(registered))
    images = []
    for i in registered:
        S = len(synthesis.images[i].sp_flags)
        has = np.zeros(S, bool)
        for col_img, col_sp in ((0, 1), (2, 3)):
            rows = edges[edges[:, col_img] == i]
            has[rows[:, col_sp][(rows[:, col_sp] >= 0) & (rows[:, col_sp] < S)]] = True
        images.append(package_image(ingest.names[i], calib.cameras[i], ingest.images[i], sps.images[i].labels,
                                    synthesis.images[i].sp_flags, synthesis.images[i].samples,
                                    warps.images[i], has))
    mapped = np.column_stack([to_package[edges[:, 0]], edges[:, 1], to_package[edges[:, 2]], edges[:, 3]]) \
        if len(edges) else np.zeros((0, 4), np.int64)
    mapped = mapped[(mapped[:, 0] >= 0) & (mapped[:, 2] >= 0)]
    extras: dict[str, NDArray[Any]] = {}
    proxy: Any = results.get("proxy_mesh")
    if getattr(proxy, "vertices", None) is not None and getattr(proxy, "faces", None) is not None:
        extras["proxy_vertices"] = np.asarray(proxy.vertices, np.float32).reshape(-1, 3)
        extras["proxy_faces"] = np.asarray(proxy.faces, np.int32).reshape(-1, 3)
    return Package(root="", manifest={}, images=images, correspondences=mapped.astype(np.int32),
                   points=global_points(results, max_points), extras=extras)


def manifest_sections(results: dict[str, Any]) -> dict[str, Any]:
    """Manifest sections about optional effects and the stats of synthesis and warping.

    `effects.sky`: per ingested image whether the sky stage ran and why (absent stage: not run);
    `effects.holes`: superpixels left without depth after synthesis (the renderer's hole filling runs
    only where they show). `depth_synthesis_stats` / `warp_stats`: the stages' own totals.
    """
    ingest = results["ingest"]
    sky = results.get("sky")
    if sky is not None:
        sky_entries = [{"image": n, "ran": bool(r), "reason": str(why)}
                       for n, r, why in zip(ingest.names, sky.ran, sky.reason, strict=True)]
    else:
        sky_entries = [{"image": n, "ran": False, "reason": "sky stage did not run"} for n in ingest.names]
    synthesis = results.get("depth_synthesis")
    holes = int(synthesis.stats.get("holes", 0)) if synthesis is not None else 0
    out: dict[str, Any] = {"effects": {"sky": sky_entries, "holes": holes}}
    if synthesis is not None:
        out["depth_synthesis_stats"] = {k: float(v) for k, v in synthesis.stats.items()}
    warps = results.get("warp_operators")
    if warps is not None:
        out["warp_stats"] = {k: float(v) for k, v in warps.stats.items()}
    return out
