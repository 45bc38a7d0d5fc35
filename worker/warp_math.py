"""Local shape-preserving warp operators (thesis ch. 4, DESIGN.md §4): the pure numpy math.

Every superpixel gets a regular grid over its bounding box (square cells of `cell_size` pixels, two
triangles per cell). In a novel view its vertices ṽ minimise

    E(ṽ) = wp · Σ_samples |interp(ṽ, z_s) − q_s|²            (reprojection term)
         + ws · Σ_triangles |ṽ3 − ṽ1 − c_T (ṽ2 − ṽ1)|²       (similarity term, Liu et al. 2009)
         + λ  · Σ_vertices |ṽ − (α·v + β)|²                  (weak regulariser)

with positions as complex numbers x + i·y: z_s the sample's pixel in its own image, q_s the sample
reprojected into the novel view, v the rest (input-image) vertex positions, c_T = (v3 − v1)/(v2 − v1)
from the rest triangle, interp the bilinear (default) or barycentric weights of the cell containing
z_s. (α, β) is the least-squares similarity taking the fit samples' z to their q; it is linear in q,
so the whole energy is a complex quadratic whose minimiser is linear in q: ṽ = W q with

    W = N⁻¹ (wp·Bᵀ + λ·G),   N = wp·BᵀB + ws·SᴴS + λ·I,   G = v·f_αᵀ + f_βᵀ

(B real data weights, S similarity rows, f_α, f_β the rows giving α and β from q). N does not depend on
the novel view, so W is precomputed per superpixel and shipped.

Properties (tested): the rows of W sum to 1 (a translation of all q translates the grid) and any
similarity applied to all q moves the grid by that similarity — in particular q = z gives back the
rest grid. The λ·I part bounds the condition number of N by roughly λ_max(N)/λ.

Degenerate superpixels. With ≥ 2 distinct samples the similarity (α, β) is determined (collinear
samples are fine for a similarity: the complex fit needs only two distinct points). With one sample,
or samples whose RMS spread is below `min_fit_spread_px` (coincident), α cannot be fixed linearly
from the superpixel alone, so the fit borrows the `neighbor_samples` nearest samples of the same image
from other superpixels (they enter only the regulariser's fit, never the reprojection term): the
superpixel keeps its own sample(s) exactly and takes its scale/rotation from its neighbourhood. If
that is still degenerate (an image with a single sample position) the superpixel is unusable. A linear
operator cannot express "translate only" (it would need a constant term), which is why the neighbours
are borrowed instead. Superpixels without samples are unusable (grid_shape 0, no operator).

Grid layout (vertex order, triangles) and the ragged arrays the operators are stored in:
proto.package.ImageWarp.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from proto.package import ImageWarp
from worker.grouping import group_median

log = logging.getLogger(__name__)

INTERPOLATIONS = ("bilinear", "barycentric")


@dataclass(frozen=True)
class WarpParams:
    """Parameters of the local warp (see the module docstring for the energy)."""

    cell_size: float = 10.0
    """Grid cell edge in pixels."""
    data_weight: float = 4.0
    """wp, weight of the reprojection term (thesis: 4)."""
    shape_weight: float = 1.0
    """ws, weight of the similarity term (thesis: 1)."""
    regularizer_weight: float = 0.01
    """λ, weight per vertex of the pull towards the samples' least-squares similarity."""
    max_samples: int = 24
    """Cap on the reprojection samples per superpixel (chosen spatially stratified over the cells)."""
    min_fit_spread_px: float = 1.0
    """RMS distance of the fit samples to their mean below which the similarity fit is degenerate."""
    neighbor_samples: int = 8
    """Samples of other superpixels borrowed by a degenerate superpixel's similarity fit."""
    interpolation: str = "bilinear"
    """How a sample's warped position follows the grid: "bilinear" over its cell (4 vertices) or
    "barycentric" over its triangle (3 vertices, exactly what the rasteriser interpolates)."""
    seed: int = 0
    """Seed of the stratified sample selection."""
    max_depth_deviation: float = math.inf
    """Samples whose depth differs from their superpixel's median sample depth by more than this
    fraction of it are not fitted (outliers, or the far side of a depth edge the superpixel straddles:
    fitting them shears the whole grid). Needs the sample depths; inf keeps every sample."""
    seam_samples: int = 0
    """Extra samples per superpixel taken from its neighbours: samples of other superpixels within
    `seam_radius` px of its region whose depth is within `max_depth_deviation` (10 % if that is off)
    of its median. They enter the reprojection term, so two adjacent superpixels on one surface are
    pulled to the same place where they meet (fewer seams); 0 = the thesis's own-samples-only fit."""
    seam_radius: float = 3.0
    """How far (px, Euclidean) outside its region a superpixel looks for seam samples."""

    def validate(self) -> None:
        """Raise ValueError with the offending field when a parameter is out of range."""
        if not (math.isfinite(self.cell_size) and self.cell_size > 0):
            raise ValueError(f"cell_size must be a positive number of pixels, got {self.cell_size}")
        for name in ("data_weight", "shape_weight", "regularizer_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        if self.max_samples < 1 or self.neighbor_samples < 1:
            raise ValueError("max_samples and neighbor_samples must be at least 1")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {self.interpolation!r}")
        if not self.max_depth_deviation > 0:
            raise ValueError(f"max_depth_deviation must be > 0 (inf: off), got {self.max_depth_deviation}")
        if self.seam_samples < 0 or not (math.isfinite(self.seam_radius) and self.seam_radius > 0):
            raise ValueError("seam_samples must be >= 0 and seam_radius a positive number of pixels")


# --- grids ------------------------------------------------------------------------------------------


def superpixel_grids(labels: NDArray[np.integer], n_superpixels: int,
                     cell_size: float) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """Grid origin (S, 2) (x, y) and vertex counts (S, 2) (nx, ny) covering each superpixel's pixels.

    The pixels of a superpixel span [x0 − ½, x1 + ½] (centres at integers); the grid is centred on that
    box. Absent labels get shape (0, 0).
    """
    origin = np.zeros((n_superpixels, 2), np.float64)
    shape = np.zeros((n_superpixels, 2), np.int32)
    boxes = ndimage.find_objects(np.asarray(labels, np.int64) + 1, max_label=n_superpixels)
    for s, box in enumerate(boxes):
        if box is None:
            continue
        ys, xs = box
        for axis, sl in ((0, xs), (1, ys)):
            extent = sl.stop - sl.start
            cells = max(1, math.ceil(extent / cell_size - 1e-9))
            origin[s, axis] = sl.start - 0.5 - 0.5 * (cells * cell_size - extent)
            shape[s, axis] = cells + 1
    return origin, shape


@lru_cache(maxsize=256)
def similarity_normal(nx: int, ny: int) -> NDArray[np.complex128]:
    """SᴴS (n_v × n_v) of the similarity term of an nx × ny vertex grid (independent of cell size)."""
    rows = similarity_rows(nx, ny)
    out = rows.conj().T @ rows
    out.setflags(write=False)
    return out


def similarity_rows(nx: int, ny: int) -> NDArray[np.complex128]:
    """S (2·cells × n_v): row T gives ṽ3 − ṽ1 − c_T (ṽ2 − ṽ1) for triangle T = (v1, v2, v3)."""
    ncx, ncy = nx - 1, ny - 1
    grid_i, grid_j = np.meshgrid(np.arange(ncx), np.arange(ncy))
    ii, jj = grid_i.ravel(), grid_j.ravel()
    v00, v10 = jj * nx + ii, jj * nx + ii + 1
    v01, v11 = (jj + 1) * nx + ii, (jj + 1) * nx + ii + 1
    unit = np.array([0, 1, 1 + 1j, 1j])  # rest positions of v00, v10, v11, v01 in cell units
    rows = np.zeros((2 * ncx * ncy, nx * ny), np.complex128)
    for t, (a, b, c) in enumerate(((0, 1, 2), (0, 2, 3))):
        verts = (v00, v10, v11, v01)
        coef = (unit[c] - unit[a]) / (unit[b] - unit[a])
        r = np.arange(ncx * ncy) * 2 + t
        rows[r, verts[a]] += coef - 1.0
        rows[r, verts[b]] += -coef
        rows[r, verts[c]] += 1.0
    return rows


def rest_vertices(origin: NDArray[np.float64], nx: int, ny: int, cell_size: float) -> NDArray[np.complex128]:
    """(b, nx·ny) complex rest positions of the grids with the given origins (b, 2)."""
    jj, ii = np.divmod(np.arange(nx * ny), nx)
    local = cell_size * (ii + 1j * jj)
    return (origin[:, 0] + 1j * origin[:, 1])[:, None] + local[None, :]


def interpolation_weights(local: NDArray[np.float64], nx: int, ny: int,
                          mode: str) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Vertex indices and weights (…, 4) of points at grid-local positions (…, 2) in cell units.

    Points are attributed to the nearest cell (clipped at the border, where the weights extrapolate
    linearly, so interpolating the rest grid still gives back the point). Barycentric weights use 3
    vertices; the 4th weight is 0.
    """
    ci = np.clip(np.floor(local[..., 0]), 0, nx - 2).astype(np.int64)
    cj = np.clip(np.floor(local[..., 1]), 0, ny - 2).astype(np.int64)
    u = local[..., 0] - ci
    v = local[..., 1] - cj
    k00 = cj * nx + ci
    idx = np.stack([k00, k00 + 1, k00 + nx + 1, k00 + nx], axis=-1)  # v00, v10, v11, v01
    if mode == "bilinear":
        w = np.stack([(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v], axis=-1)
    else:
        upper = u >= v  # triangle (v00, v10, v11); else (v00, v11, v01)
        w = np.where(upper[..., None],
                     np.stack([1 - u, u - v, v, np.zeros_like(u)], axis=-1),
                     np.stack([1 - v, np.zeros_like(u), u, v - u], axis=-1))
    return idx, w


# --- sample selection -------------------------------------------------------------------------------


def assign_samples(labels: NDArray[np.integer], xy: NDArray[np.floating]) -> NDArray[np.int64]:
    """Superpixel of each sample (the label of its nearest pixel centre); −1 when off-image/non-finite."""
    h, w = labels.shape
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    ok = np.all(np.isfinite(xy), axis=1)
    px = np.rint(np.where(ok, xy[:, 0], -1)).astype(np.int64)
    py = np.rint(np.where(ok, xy[:, 1], -1)).astype(np.int64)
    ok &= (px >= 0) & (px < w) & (py >= 0) & (py < h)
    sp = np.full(len(xy), -1, np.int64)
    sp[ok] = labels[py[ok], px[ok]]
    return sp


def median_sample_depth(sample_sp: NDArray[np.int64], depth: NDArray[np.float64],
                        n_superpixels: int) -> NDArray[np.float64]:
    """(S,) median depth of each superpixel's samples (finite depths of samples with sample_sp ≥ 0);
    NaN where a superpixel has none."""
    ok = (sample_sp >= 0) & np.isfinite(depth)
    return group_median(sample_sp[ok], depth[ok], n_superpixels)


def reject_depth_outliers(sample_sp: NDArray[np.int64], depth: NDArray[np.float64], n_superpixels: int,
                          tolerance: float) -> NDArray[np.int64]:
    """`sample_sp` with −1 for samples whose depth is non-finite or differs from the median depth of
    their superpixel's samples by more than `tolerance` × that median (a superpixel keeps at least
    the samples at its median)."""
    out = sample_sp.copy()
    out[(sample_sp >= 0) & ~np.isfinite(depth)] = -1
    med = median_sample_depth(out, depth, n_superpixels)
    valid = np.flatnonzero(out >= 0)
    m = med[out[valid]]
    out[valid[np.abs(depth[valid] - m) > tolerance * np.abs(m)]] = -1
    return out


def seam_candidates(labels: NDArray[np.integer], xy: NDArray[np.float64], sample_sp: NDArray[np.int64],
                    median: NDArray[np.float64], depth: NDArray[np.float64], radius: float,
                    tolerance: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(sample, superpixel) pairs for seam samples: superpixel s ≠ the sample's own has a pixel within
    `radius` px of the sample's pixel, and the sample's depth is within `tolerance` × s's median.
    Returns (sample indices, superpixels), each pair once."""
    h, w = labels.shape
    own = np.flatnonzero(sample_sp >= 0)
    if len(own) == 0 or h == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    px = np.rint(xy[own, 0]).astype(np.int64)
    py = np.rint(xy[own, 1]).astype(np.int64)
    r = int(math.floor(radius))
    offsets = [(dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1)
               if 0 < dx * dx + dy * dy <= radius * radius]
    cand = np.stack([labels[np.clip(py + dy, 0, h - 1), np.clip(px + dx, 0, w - 1)] for dx, dy in offsets],
                    axis=1).astype(np.int64)
    # each (sample, superpixel) pair once: sort every row, keep the first of each run
    cand.sort(axis=1)
    first = np.ones(cand.shape, bool)
    first[:, 1:] = cand[:, 1:] != cand[:, :-1]
    m = np.broadcast_to(own[:, None], cand.shape)[first]
    s = cand[first]
    med = median[s]
    ok = (s != sample_sp[m]) & np.isfinite(med) & (np.abs(depth[m] - med) <= tolerance * np.abs(med))
    return m[ok], s[ok]


def select_samples(sample_sp: NDArray[np.int64], xy: NDArray[np.float64], origin: NDArray[np.float64],
                   shape: NDArray[np.int32],
                   params: WarpParams) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """At most `max_samples` samples per superpixel, round-robin over its grid cells.

    `sample_sp` (M,) is the superpixel of each sample (−1 = ignore). Returns (chosen sample indices
    grouped by superpixel, (S+1,) offsets).
    """
    S = len(shape)
    cand = np.flatnonzero((sample_sp >= 0) & (shape[np.maximum(sample_sp, 0), 0] > 0))
    sp = sample_sp[cand]
    local = (xy[cand] - origin[sp]) / params.cell_size
    ncx = shape[sp, 0] - 1
    ci = np.clip(np.floor(local[:, 0]), 0, ncx - 1).astype(np.int64)
    cj = np.clip(np.floor(local[:, 1]), 0, shape[sp, 1] - 2).astype(np.int64)
    cell = cj * ncx + ci
    # random order, then stable integer sorts: by (superpixel, cell), then by (superpixel, rank in cell)
    perm = np.random.default_rng(params.seed).permutation(len(cand))
    sp_p, cell_p = sp[perm], cell[perm]
    order = np.argsort(sp_p * (int(cell_p.max(initial=0)) + 1) + cell_p, kind="stable")
    sp_o, cell_o = sp_p[order], cell_p[order]
    new_run = np.ones(len(order), bool)
    new_run[1:] = (sp_o[1:] != sp_o[:-1]) | (cell_o[1:] != cell_o[:-1])
    run_start = np.maximum.accumulate(np.where(new_run, np.arange(len(order)), 0))
    rank_in_cell = np.arange(len(order)) - run_start
    order2 = np.argsort(sp_o * (int(rank_in_cell.max(initial=0)) + 1) + rank_in_cell, kind="stable")
    sp2 = sp_o[order2]
    first = np.searchsorted(sp2, np.arange(S), side="left")
    rank_in_sp = np.arange(len(order2)) - first[sp2]
    keep = rank_in_sp < params.max_samples
    chosen = cand[perm][order][order2][keep]
    counts = np.bincount(sp2[keep], minlength=S)
    offsets = np.zeros(S + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return chosen, offsets


def add_seam_samples(labels: NDArray[np.integer], xy: NDArray[np.float64], sample_sp: NDArray[np.int64],
                     depth: NDArray[np.float64], origin: NDArray[np.float64], shape: NDArray[np.int32],
                     chosen: NDArray[np.int64], offsets: NDArray[np.int64],
                     params: WarpParams) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each superpixel's chosen own samples followed by up to `seam_samples` of its neighbours'
    (see WarpParams.seam_samples), stratified over its grid cells like its own. Superpixels without
    own samples get none (they stay unusable)."""
    S = len(shape)
    tol = params.max_depth_deviation if math.isfinite(params.max_depth_deviation) else 0.1
    m, s = seam_candidates(labels, xy, sample_sp, median_sample_depth(sample_sp, depth, S), depth,
                           params.seam_radius, tol)
    has_own = np.diff(offsets) > 0
    keep = has_own[s]
    m, s = m[keep], s[keep]
    seam_params = replace(params, max_samples=params.seam_samples)
    extra, extra_off = select_samples(s, xy[m], origin, shape, seam_params)
    extra = m[extra]
    n_own, n_extra = np.diff(offsets), np.diff(extra_off)
    new_off = np.zeros(S + 1, np.int64)
    np.cumsum(n_own + n_extra, out=new_off[1:])
    out = np.empty(int(new_off[-1]), np.int64)
    out[np.repeat(new_off[:-1], n_own) + _ranges(n_own)] = chosen
    out[np.repeat(new_off[:-1] + n_own, n_extra) + _ranges(n_extra)] = extra
    return out, new_off


def _spread(z: NDArray[np.complex128]) -> float:
    return float(np.sqrt(np.mean(np.abs(z - z.mean()) ** 2))) if len(z) else 0.0


# --- operators --------------------------------------------------------------------------------------


@dataclass
class WarpStats:
    """What `compute_image_warp` did, for the manifest."""

    n_superpixels: int
    n_usable: int
    n_no_samples: int
    """Superpixels without a single sample (unusable)."""
    n_borrowed: int
    """Degenerate superpixels (one sample, or coincident samples) whose fit borrowed neighbours."""
    n_degenerate_unusable: int
    """Degenerate superpixels with no usable neighbourhood either (unusable)."""
    worst_condition_number: float
    triangles: int
    operator_bytes: int


def compute_image_warp(labels: NDArray[np.integer], sample_xy: NDArray[np.floating], params: WarpParams,
                       usable: NDArray[np.bool_] | None = None,
                       n_superpixels: int | None = None,
                       sample_depth: NDArray[np.floating] | None = None) -> tuple[ImageWarp, WarpStats]:
    """Warp operators of every superpixel of one image.

    labels (H, W) superpixel ids; sample_xy (M, 2) pixel positions of the image's samples (the operator
    columns index into these); usable (S,) false for superpixels never to be warped (e.g. flagged
    SP_UNUSABLE upstream); sample_depth (M,) their depths (any unit), used to leave out samples farther
    than params.max_depth_deviation from their superpixel's median. Returns the ImageWarp (complex64
    operators) and statistics.
    """
    params.validate()
    labels = np.asarray(labels)
    S = int(n_superpixels if n_superpixels is not None else (labels.max() + 1 if labels.size else 0))
    xy = np.asarray(sample_xy, np.float64).reshape(-1, 2)
    z_all = xy[:, 0] + 1j * xy[:, 1]
    origin, shape = superpixel_grids(labels, S, params.cell_size)
    if usable is not None:
        shape[~np.asarray(usable, bool)] = 0
    sample_sp, chosen, own_off = _choose_operator_samples(labels, xy, sample_depth, origin, shape, S, params)
    n_own = np.diff(own_off)
    no_samples = (shape[:, 0] > 0) & (n_own == 0)
    shape[no_samples] = 0

    fit_lists, still_degenerate = _borrow_neighbour_fits(xy, z_all, sample_sp, chosen, own_off, n_own, shape,
                                                         params)
    shape[still_degenerate] = 0
    usable_now = shape[:, 0] > 0
    n_fit, n_data, sample_offset, sample_index = _operator_sample_layout(chosen, own_off, n_own, usable_now,
                                                                         fit_lists, S)
    vertex_offset, operator_offset, operators, cond = _assemble_operators(
        shape, usable_now, origin, z_all, sample_index, sample_offset, n_fit, n_data, params, S)

    warp = ImageWarp(
        grid_origin=np.where(usable_now[:, None], origin, 0).astype(np.float32),
        grid_shape=np.where(usable_now[:, None], shape, 0).astype(np.int32),
        cell_size=float(params.cell_size),
        vertex_offset=vertex_offset,
        sample_offset=sample_offset,
        sample_index=sample_index,
        operator_offset=operator_offset,
        operators=operators,
        condition_numbers=cond,
    )
    stats = WarpStats(
        n_superpixels=S,
        n_usable=int(usable_now.sum()),
        n_no_samples=int(no_samples.sum()),
        n_borrowed=len(fit_lists),
        n_degenerate_unusable=len(still_degenerate),
        worst_condition_number=float(cond.max()) if S else 0.0,
        triangles=int(2 * np.sum(np.where(usable_now, (shape[:, 0] - 1) * (shape[:, 1] - 1), 0))),
        operator_bytes=int(operators.nbytes),
    )
    return warp, stats


def _choose_operator_samples(labels: NDArray[np.integer], xy: NDArray[np.float64],
                             sample_depth: NDArray[np.floating] | None, origin: NDArray[np.float64],
                             shape: NDArray[np.int32], S: int, params: WarpParams,
                             ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Superpixel of each sample (−1: not fitted) and each superpixel's reprojection samples.

    Returns (sample_sp (M,), chosen sample indices grouped by superpixel, (S+1,) offsets): the own
    samples left after depth-outlier rejection, stratified and capped, then any seam samples.
    """
    sample_sp = assign_samples(labels, xy)
    if sample_depth is not None and math.isfinite(params.max_depth_deviation):
        sample_sp = reject_depth_outliers(sample_sp, np.asarray(sample_depth, np.float64).reshape(-1), S,
                                          params.max_depth_deviation)
    chosen, own_off = select_samples(sample_sp, xy, origin, shape, params)
    if params.seam_samples > 0 and sample_depth is not None:
        depth = np.asarray(sample_depth, np.float64).reshape(-1)
        chosen, own_off = add_seam_samples(labels, xy, sample_sp, depth, origin, shape, chosen, own_off,
                                           params)
    return sample_sp, chosen, own_off


def _borrow_neighbour_fits(xy: NDArray[np.float64], z_all: NDArray[np.complex128],
                           sample_sp: NDArray[np.int64], chosen: NDArray[np.int64],
                           own_off: NDArray[np.int64], n_own: NDArray[np.int64], shape: NDArray[np.int32],
                           params: WarpParams) -> tuple[dict[int, NDArray[np.int64]], NDArray[np.int64]]:
    """Similarity-fit samples of the degenerate superpixels (own samples + borrowed neighbours).

    Returns ({superpixel: fit sample indices} for those the neighbours make non-degenerate, the
    superpixels that stay degenerate). A light loop: only a handful of superpixels per image.
    """
    fit_lists: dict[int, NDArray[np.int64]] = {}
    still_degenerate: list[int] = []
    spreads = _group_spread(z_all[chosen], own_off)
    degenerate = np.flatnonzero((shape[:, 0] > 0) & (spreads < params.min_fit_spread_px))
    if len(degenerate):
        pool = np.flatnonzero(sample_sp >= 0)
        tree = cKDTree(xy[pool]) if len(pool) else None
        for s in degenerate:
            own = chosen[own_off[s]:own_off[s + 1]]
            extra = np.zeros(0, np.int64)
            if tree is not None:
                k = min(len(pool), params.neighbor_samples + int(n_own[s]))
                _, nn = tree.query(xy[own].mean(axis=0), k=k)
                nn = pool[np.atleast_1d(nn)]
                extra = nn[sample_sp[nn] != s][: params.neighbor_samples]
            fit = np.concatenate([own, extra])
            if _spread(z_all[fit]) < params.min_fit_spread_px:
                still_degenerate.append(int(s))
            else:
                fit_lists[int(s)] = fit
    return fit_lists, np.array(still_degenerate, np.int64)


def _operator_sample_layout(chosen: NDArray[np.int64], own_off: NDArray[np.int64], n_own: NDArray[np.int64],
                            usable: NDArray[np.bool_], fit_lists: dict[int, NDArray[np.int64]],
                            S: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64],
                                             NDArray[np.int32]]:
    """Operator columns of every usable superpixel: its own samples, or its borrowed fit list.

    Returns (n_fit (S,) columns, n_data (S,) of them in the reprojection term, (S+1,) sample_offset,
    sample_index).
    """
    n_fit = np.where(usable, n_own, 0)
    for sp_id, fit in fit_lists.items():
        n_fit[sp_id] = len(fit)
    n_data = np.where(usable, n_own, 0)

    sample_offset = np.zeros(S + 1, np.int64)
    np.cumsum(n_fit, out=sample_offset[1:])
    sample_index = np.empty(int(sample_offset[-1]), np.int32)
    plain = usable.copy()
    plain[list(fit_lists)] = False
    # vectorised copy of the non-degenerate superpixels' own samples
    ps = np.flatnonzero(plain)
    lens = n_own[ps]
    src = np.repeat(own_off[ps], lens) + _ranges(lens)
    dst = np.repeat(sample_offset[ps], lens) + _ranges(lens)
    sample_index[dst] = chosen[src]
    for sp_id, fit in fit_lists.items():
        sample_index[sample_offset[sp_id]:sample_offset[sp_id + 1]] = fit
    return n_fit, n_data, sample_offset, sample_index


def _assemble_operators(shape: NDArray[np.int32], usable: NDArray[np.bool_], origin: NDArray[np.float64],
                        z_all: NDArray[np.complex128], sample_index: NDArray[np.int32],
                        sample_offset: NDArray[np.int64], n_fit: NDArray[np.int64], n_data: NDArray[np.int64],
                        params: WarpParams, S: int) -> tuple[NDArray[np.int64], NDArray[np.int64],
                                                             NDArray[np.complex64], NDArray[np.float32]]:
    """Solve the operators of all usable superpixels, one batch per grid shape, into the flat layout.

    Returns (vertex_offset (S+1,), operator_offset (S+1,), operators (complex64), condition numbers (S,)).
    """
    n_v = np.where(usable, shape[:, 0] * shape[:, 1], 0).astype(np.int64)
    vertex_offset = np.zeros(S + 1, np.int64)
    np.cumsum(n_v, out=vertex_offset[1:])
    operator_offset = np.zeros(S + 1, np.int64)
    np.cumsum(n_v * n_fit, out=operator_offset[1:])
    operators = np.zeros(int(operator_offset[-1]), np.complex64)
    cond = np.zeros(S, np.float32)

    keys = shape[:, 0].astype(np.int64) * 100_003 + shape[:, 1]
    for key in np.unique(keys[usable]):
        members = np.flatnonzero(usable & (keys == key))
        nx, ny = int(shape[members[0], 0]), int(shape[members[0], 1])
        W, c = _solve_group(members, nx, ny, origin, z_all, sample_index, sample_offset, n_fit, n_data,
                            params)
        cond[members] = c
        # scatter each (n_v, n_fit) block, row-major, to its offset (padding columns dropped)
        nf_m = n_fit[members]
        keep = np.broadcast_to(np.arange(W.shape[2])[None, None, :] < nf_m[:, None, None], W.shape)
        bb, rr, cc = np.nonzero(keep)
        operators[operator_offset[members][bb] + rr * nf_m[bb] + cc] = W[bb, rr, cc]
    return vertex_offset, operator_offset, operators, cond


def _ranges(lengths: NDArray[np.int64]) -> NDArray[np.int64]:
    """Concatenation of arange(n) for each n."""
    total = int(lengths.sum())
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    return np.arange(total, dtype=np.int64) - starts


def _group_spread(z: NDArray[np.complex128], offsets: NDArray[np.int64]) -> NDArray[np.float64]:
    """RMS distance to the mean of each group of z (groups given by offsets); 0 for empty groups."""
    counts = np.diff(offsets)
    S = len(counts)
    gid = np.repeat(np.arange(S), counts)
    n = np.maximum(counts, 1)
    mean = (np.bincount(gid, z.real, S) + 1j * np.bincount(gid, z.imag, S)) / n
    d2 = np.abs(z - mean[gid]) ** 2
    return np.sqrt(np.bincount(gid, d2, S) / n)


def _solve_group(members: NDArray[np.int64], nx: int, ny: int, origin: NDArray[np.float64],
                 z_all: NDArray[np.complex128], sample_index: NDArray[np.int32],
                 sample_offset: NDArray[np.int64], n_fit: NDArray[np.int64], n_data: NDArray[np.int64],
                 params: WarpParams) -> tuple[NDArray[Any], NDArray[Any]]:
    """Operators (b, n_v, nf_max) and condition numbers (b,) of superpixels sharing one grid shape."""
    b, nv = len(members), nx * ny
    nf = int(n_fit[members].max())
    col = np.arange(nf)
    fit_mask = col[None, :] < n_fit[members][:, None]
    data_mask = col[None, :] < n_data[members][:, None]
    pos = np.where(fit_mask, sample_offset[members][:, None] + col[None, :], 0)
    z = np.where(fit_mask, z_all[sample_index[pos]] if len(sample_index) else 0, 0)

    # reprojection rows: B (b, nf, nv), zero rows for padding and borrowed samples
    o = origin[members]
    local = np.stack([(z.real - o[:, 0:1]), (z.imag - o[:, 1:2])], axis=-1) / params.cell_size
    vidx, w = interpolation_weights(local, nx, ny, params.interpolation)
    w = w * data_mask[..., None]
    B = np.zeros((b, nf, nv))
    bi = np.broadcast_to(np.arange(b)[:, None, None], vidx.shape)
    ri = np.broadcast_to(col[None, :, None], vidx.shape)
    np.add.at(B, (bi, ri, vidx), w)

    # least-squares similarity of the fit samples: α = Σ conj(dz)·q / Σ|dz|², β = q̄ − α·z̄
    m = fit_mask.astype(np.float64)
    cnt = m.sum(axis=1, keepdims=True)
    zbar = (z * m).sum(axis=1, keepdims=True) / cnt
    dz = (z - zbar) * m
    denom = (np.abs(dz) ** 2).sum(axis=1, keepdims=True)
    f_alpha = np.conj(dz) / denom
    f_beta = m / cnt - zbar * f_alpha
    v = rest_vertices(o, nx, ny, params.cell_size)

    lam, wp, ws = params.regularizer_weight, params.data_weight, params.shape_weight
    Bt = np.swapaxes(B, 1, 2)
    N = (wp * (Bt @ B) + ws * similarity_normal(nx, ny)[None] + lam * np.eye(nv)[None]).astype(np.complex128)
    R = wp * Bt + lam * (v[:, :, None] * f_alpha[:, None, :] + f_beta[:, None, :])
    W = np.linalg.solve(N, R)
    eig = np.linalg.eigvalsh(N)
    cond = eig[:, -1] / np.maximum(eig[:, 0], np.finfo(np.float64).tiny)
    return W, cond


# --- applying operators (numpy reference of what the renderer does per frame) ------------------------


def _operator_entries(warp: ImageWarp) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """For each entry of `warp.operators`: its global vertex index and its sample index."""
    n_v = np.diff(warp.vertex_offset)
    n_s = np.diff(warp.sample_offset)
    sizes = n_v * n_s
    local = _ranges(sizes)
    sp = np.repeat(np.arange(len(n_v)), sizes)
    ns = np.maximum(n_s[sp], 1)
    row, col = np.divmod(local, ns)
    return warp.vertex_offset[sp] + row, warp.sample_index[warp.sample_offset[sp] + col].astype(np.int64)


def warped_vertices(warp: ImageWarp, q: NDArray[np.complexfloating]) -> NDArray[np.complex128]:
    """All warped vertices (Σ n_v,) (flat, in `vertex_offset` order) for projected samples q (M,) x+iy."""
    vert, sample = _operator_entries(warp)
    prod = warp.operators.astype(np.complex128) * np.asarray(q, np.complex128)[sample]
    total = int(warp.vertex_offset[-1])
    return np.bincount(vert, prod.real, total) + 1j * np.bincount(vert, prod.imag, total)


def rest_grid(warp: ImageWarp) -> NDArray[np.complex128]:
    """Rest positions of all vertices (Σ n_v,) (flat, in `vertex_offset` order), x + i·y pixels."""
    n_v = np.diff(warp.vertex_offset)
    sp = np.repeat(np.arange(len(n_v)), n_v)
    k = _ranges(n_v)
    nx = np.maximum(warp.grid_shape[sp, 0].astype(np.int64), 1)
    j, i = np.divmod(k, nx)
    o = warp.grid_origin[sp].astype(np.float64)
    return (o[:, 0] + warp.cell_size * i) + 1j * (o[:, 1] + warp.cell_size * j)
