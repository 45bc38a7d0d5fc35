"""Depth from the plane around a superpixel: the refinement depth synthesis applies to blank patches
of a planar surface (window panes, plain wall panels) that the reconstruction missed.

A world plane has inverse depth linear in the pixel coordinates: 1/z = a·x + b·y + c. When one such
plane explains the reconstructed superpixels a few adjacency steps around a target (all those it
touches and nearly all the others, within `tolerance`, after one trimming pass) and they surround it
(no gap of half a turn or more in their directions seen from its centroid), the target lies on that
surface with high probability, and the plane's depth beats the thesis's interpolation from
colour-similar sources elsewhere in the image (which put window panes on a façade up to ~7 % off its
plane on entry-P10, i.e. pixels of parallax). Targets near another surface (a tree before a wall, a
car between road and wall) fail the test and keep the thesis's depth.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def fit_inverse_depth_plane(xy: FloatArray, depth: FloatArray, tolerance: float,
                            min_inliers: float = 0.8) -> FloatArray | None:
    """(a, b, c) with 1/z ≈ a·x + b·y + c fitted to samples (m, 2)/(m,), or None when fewer than 3
    samples, a degenerate layout, or when fewer than `min_inliers` of the samples lie within
    `tolerance` (relative inverse depth) of the plane fitted to the inliers of a first fit."""
    if len(depth) < 3:
        return None
    A = np.column_stack([xy, np.ones(len(depth))])
    inv = 1.0 / depth
    keep = np.ones(len(depth), bool)
    coef = None
    for widen in (3.0, 1.0):  # trim at 3× the tolerance, refit, then count inliers at 1×
        if keep.sum() < 3:
            return None
        coef, _res, rank, _sv = np.linalg.lstsq(A[keep], inv[keep], rcond=None)
        if rank < 3:
            return None
        keep = np.abs(A @ coef - inv) / inv <= widen * tolerance
    if coef is None or keep.mean() < min_inliers:
        return None
    return np.asarray(coef, np.float64)


def surrounds(center: FloatArray, points: FloatArray) -> bool:
    """Whether `points` (k, 2) leave no angular gap ≥ π around `center` (2,)."""
    d = points - center
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    if len(d) < 3:
        return False
    ang = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return bool(gaps.max() < np.pi)


def adjacency_lists(adjacency: IntArray, count: int) -> list[IntArray]:
    """Neighbours of each of `count` superpixels from (E, 2) adjacency pairs."""
    a = np.concatenate([adjacency[:, 0], adjacency[:, 1]])
    b = np.concatenate([adjacency[:, 1], adjacency[:, 0]])
    order = np.argsort(a, kind="stable")
    bounds = np.searchsorted(a[order], np.arange(count + 1))
    return [b[order[bounds[i]:bounds[i + 1]]] for i in range(count)]


def ring_neighbors(target: int, neighbors: list[IntArray], rings: int) -> IntArray:
    """Superpixels within `rings` adjacency steps of `target` (itself excluded); `neighbors` from
    `adjacency_lists`."""
    seen = {target}
    frontier = [target]
    for _ in range(rings):
        nxt = {int(v) for u in frontier for v in neighbors[u]} - seen
        if not nxt:
            break
        seen |= nxt
        frontier = list(nxt)
    seen.discard(target)
    return np.array(sorted(seen), np.int64)


def plane_depths(target: int, target_xy: FloatArray, target_center: FloatArray, neighbors: list[IntArray],
                 sample_xy: FloatArray, sample_depth: FloatArray, sp_offsets: IntArray,
                 tolerance: float, min_neighbors: int, rings: int = 2,
                 min_on_plane: float = 0.9) -> FloatArray | None:
    """Depths at `target_xy` (n, 2) from the plane of the target's reconstructed neighbours, or None
    when they do not surround it or do not form one plane (see the module docstring).

    `neighbors`: adjacency lists (`adjacency_lists`); the superpixels looked at are those within
    `rings` steps, through any superpixel (blank patches often come in clusters, e.g. the panes of
    one window).
    Samples grouped by superpixel: `sample_xy[sp_offsets[s]:sp_offsets[s + 1]]` are superpixel s's
    reconstructed samples. The plane is fitted to all their samples (trimmed); a neighbour is on it
    when half of its samples are within `tolerance`, and at least `min_on_plane` of them must be."""
    nb = ring_neighbors(target, neighbors, rings)
    nb = nb[sp_offsets[nb + 1] > sp_offsets[nb]]
    if len(nb) < min_neighbors:
        return None
    counts = sp_offsets[nb + 1] - sp_offsets[nb]
    idx = np.concatenate([np.arange(sp_offsets[s], sp_offsets[s + 1]) for s in nb])
    coef = fit_inverse_depth_plane(sample_xy[idx], sample_depth[idx], tolerance)
    if coef is None:
        return None
    inv_s = sample_xy[idx] @ coef[:2] + coef[2]
    inlier = np.abs(inv_s * sample_depth[idx] - 1.0) <= tolerance
    on_plane = np.add.reduceat(inlier.astype(np.int64), np.cumsum(counts) - counts) >= 0.5 * counts
    # the target must touch reconstructed superpixels, all of them on the plane (a target next to
    # another surface may belong to it: a tree in front of a wall), `min_on_plane` of those around it
    # must be on it (a car before a wall has the road nearby), and the ones on it must surround it
    # (no extrapolation across an open side)
    adjacent = np.isin(nb, neighbors[target])
    if not adjacent.any() or not np.all(on_plane[adjacent]) or on_plane.sum() < min_neighbors:
        return None
    if on_plane.mean() < min_on_plane:
        return None
    means = np.stack([sample_xy[sp_offsets[s]:sp_offsets[s + 1]].mean(axis=0) for s in nb[on_plane]])
    if not surrounds(target_center, means):
        return None
    inv = target_xy @ coef[:2] + coef[2]
    if not np.all(np.isfinite(inv) & (inv > 0)):
        return None
    # no extrapolation in depth either: stay within the depths seen on the plane around the target
    z = 1.0 / inv
    zs = sample_depth[idx][inlier]
    if np.any(z < zs.min() * (1 - tolerance)) or np.any(z > zs.max() * (1 + tolerance)):
        return None
    return z
