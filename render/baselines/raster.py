"""A numpy triangle rasteriser with a z-buffer, for the reference (CPU) path of the baselines.

Conventions follow proto.cameras: pixel centres at integer coordinates, depth = camera z (> 0).
Interpolation is perspective-correct: 1/z and attribute/z are linear in screen space. Edges shared by
two triangles may be written by both (the z-buffer keeps one), so meshes rasterise without cracks.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera

F32 = NDArray[np.float32]

_CHUNK = 3_000_000
"""Candidate pixels processed at once (bounds the temporary memory to a few hundred MB)."""


@dataclass
class Raster:
    """Result of rasterising a mesh into an image of (H, W) pixels."""

    depth: F32
    """(H, W) camera z of the nearest surface; +inf where nothing was drawn."""
    face: NDArray[np.int32]
    """(H, W) index of the drawn triangle; −1 where nothing was drawn."""
    bary: F32
    """(H, W, 3) perspective-correct barycentric weights of the drawn triangle's vertices."""

    @property
    def covered(self) -> NDArray[np.bool_]:
        return self.face >= 0

    def interpolate(self, faces: NDArray[np.integer], attrs: NDArray[np.floating]) -> F32:
        """Per-pixel attribute (H, W, C) from per-vertex `attrs` (V, C); 0 where nothing was drawn."""
        h, w = self.face.shape
        attrs = np.asarray(attrs, dtype=np.float32)
        out = np.zeros((h, w, attrs.shape[1]), dtype=np.float32)
        m = self.face >= 0
        tri = np.asarray(faces)[self.face[m]]
        b = self.bary[m]
        out[m] = attrs[tri[:, 0]] * b[:, 0:1] + attrs[tri[:, 1]] * b[:, 1:2] + attrs[tri[:, 2]] * b[:, 2:3]
        return out


def rasterize(
    xy: NDArray[np.floating],
    z: NDArray[np.floating],
    faces: NDArray[np.integer],
    width: int,
    height: int,
    near: float = 1e-4,
) -> Raster:
    """Rasterise triangles given by screen positions `xy` (V, 2) (pixels) and depths `z` (V,).

    Triangles with a vertex at z ≤ `near`, or a non-finite vertex, are dropped (not clipped): the
    baselines' meshes are fine enough that this only loses triangles straddling the camera plane.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    depth = np.full(height * width, np.inf, dtype=np.float64)
    face_id = np.full(height * width, -1, dtype=np.int64)
    bary = np.zeros((height * width, 3), dtype=np.float64)
    if len(faces) and len(xy):
        _rasterize_into(xy, z, faces, width, height, near, depth, face_id, bary)
    return Raster(
        depth=depth.reshape(height, width).astype(np.float32),
        face=face_id.reshape(height, width).astype(np.int32),
        bary=bary.reshape(height, width, 3).astype(np.float32),
    )


def rasterize_mesh(
    camera: Camera,
    vertices: NDArray[np.floating],
    faces: NDArray[np.integer],
    width: int | None = None,
    height: int | None = None,
) -> Raster:
    """Rasterise a world-space mesh (V, 3) into `camera` (at its own size unless given)."""
    w, h = width or camera.width, height or camera.height
    cam = camera if (w, h) == (camera.width, camera.height) else camera.scaled(w, h)
    uv, zc = cam.project(np.asarray(vertices, dtype=np.float64))
    return rasterize(uv, zc, faces, w, h)


def _rasterize_into(
    xy: NDArray[np.float64],
    z: NDArray[np.float64],
    faces: NDArray[np.int64],
    width: int,
    height: int,
    near: float,
    depth: NDArray[np.float64],
    face_id: NDArray[np.int64],
    bary: NDArray[np.float64],
) -> None:
    """Draw `faces` into the flat (H·W) z-buffer `depth`, `face_id`, `bary` (updated in place)."""
    fv = _FaceVertices.of(xy, z, faces)
    boxes = _drawable_boxes(fv, width, height, near)
    if boxes is None:
        return
    for start, stop in _chunk_ranges(boxes.n_cand):
        _rasterize_chunk(fv, boxes, start, stop, width, depth, face_id, bary)


@dataclass
class _FaceVertices:
    """Per face (F,): the screen positions p0, p1, p2 (F, 2) and camera depths z0, z1, z2 of its vertices."""

    p0: NDArray[np.float64]
    p1: NDArray[np.float64]
    p2: NDArray[np.float64]
    z0: NDArray[np.float64]
    z1: NDArray[np.float64]
    z2: NDArray[np.float64]

    @classmethod
    def of(cls, xy: NDArray[np.float64], z: NDArray[np.float64], faces: NDArray[np.int64]) -> _FaceVertices:
        """Gather the vertices of `faces` (F, 3) from `xy` (V, 2) and `z` (V,)."""
        p0, p1, p2 = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
        z0, z1, z2 = z[faces[:, 0]], z[faces[:, 1]], z[faces[:, 2]]
        return cls(p0, p1, p2, z0, z1, z2)


@dataclass
class _FaceBoxes:
    """The faces that can cover a pixel centre, with their clipped pixel bounding boxes (K,)."""

    idx: NDArray[np.int64]
    """(K,) face index."""
    x_lo: NDArray[np.int64]
    """(K,) first pixel column of the box (y_lo: first row)."""
    y_lo: NDArray[np.int64]
    bw: NDArray[np.int64]
    """(K,) box width, pixels."""
    n_cand: NDArray[np.int64]
    """(K,) candidate pixels of the box (> 0)."""
    inv_area: NDArray[np.float64]
    """(K,) 1 / (twice the signed area): the barycentric normaliser."""


def _drawable_boxes(fv: _FaceVertices, width: int, height: int, near: float) -> _FaceBoxes | None:
    """The finite, non-degenerate faces in front of `near` whose boxes meet the image; None if none."""
    p0, p1, p2 = fv.p0, fv.p1, fv.p2
    ok = (
        np.isfinite(p0).all(1)
        & np.isfinite(p1).all(1)
        & np.isfinite(p2).all(1)
        & (fv.z0 > near)
        & (fv.z1 > near)
        & (fv.z2 > near)
    )
    area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    ok &= np.abs(area) > 1e-12
    # non-finite vertices are already excluded by `ok`; zero them so min/max stay quiet
    xs = np.nan_to_num(np.stack([p0[:, 0], p1[:, 0], p2[:, 0]], 1), nan=0.0, posinf=0.0, neginf=0.0)
    ys = np.nan_to_num(np.stack([p0[:, 1], p1[:, 1], p2[:, 1]], 1), nan=0.0, posinf=0.0, neginf=0.0)
    x_lo = np.ceil(xs.min(1) - 1e-9)
    x_hi = np.floor(xs.max(1) + 1e-9)
    y_lo = np.ceil(ys.min(1) - 1e-9)
    y_hi = np.floor(ys.max(1) + 1e-9)
    ok &= (x_hi >= 0) & (y_hi >= 0) & (x_lo <= width - 1) & (y_lo <= height - 1)
    idx = np.nonzero(ok)[0]
    if not len(idx):
        return None
    x_lo_i = np.clip(x_lo[idx], 0, width - 1).astype(np.int64)
    x_hi_i = np.clip(x_hi[idx], 0, width - 1).astype(np.int64)
    y_lo_i = np.clip(y_lo[idx], 0, height - 1).astype(np.int64)
    y_hi_i = np.clip(y_hi[idx], 0, height - 1).astype(np.int64)
    bw = x_hi_i - x_lo_i + 1
    n_cand = bw * (y_hi_i - y_lo_i + 1)
    keep = n_cand > 0
    idx, x_lo_i, y_lo_i, bw, n_cand = idx[keep], x_lo_i[keep], y_lo_i[keep], bw[keep], n_cand[keep]
    return _FaceBoxes(idx, x_lo_i, y_lo_i, bw, n_cand, 1.0 / area[idx])


def _chunk_ranges(n_cand: NDArray[np.int64]) -> Iterator[tuple[int, int]]:
    """Consecutive (start, stop) ranges of boxes with at most _CHUNK candidate pixels in all (at least
    one box each, so that a huge face is still drawn)."""
    ends = np.cumsum(n_cand)
    start = 0
    while start < len(n_cand):
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + _CHUNK, side="right"))
        stop = max(stop, start + 1)
        yield start, stop
        start = stop


def _rasterize_chunk(
    fv: _FaceVertices,
    boxes: _FaceBoxes,
    start: int,
    stop: int,
    width: int,
    depth: NDArray[np.float64],
    face_id: NDArray[np.int64],
    bary: NDArray[np.float64],
) -> None:
    """Draw boxes start..stop-1 into the z-buffer: the candidate pixel centres inside their face."""
    sel = slice(start, stop)
    counts = boxes.n_cand[sel]
    f_local = np.repeat(np.arange(start, stop), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    off = np.arange(int(counts.sum()), dtype=np.int64) - first
    px = boxes.x_lo[f_local] + off % boxes.bw[f_local]
    py = boxes.y_lo[f_local] + off // boxes.bw[f_local]
    f = boxes.idx[f_local]
    a, b, c = fv.p0[f], fv.p1[f], fv.p2[f]
    # barycentric coordinates from edge functions (screen space)
    w0 = ((b[:, 0] - px) * (c[:, 1] - py) - (b[:, 1] - py) * (c[:, 0] - px)) * boxes.inv_area[f_local]
    w1 = ((c[:, 0] - px) * (a[:, 1] - py) - (c[:, 1] - py) * (a[:, 0] - px)) * boxes.inv_area[f_local]
    w2 = 1.0 - w0 - w1
    # a small tolerance: pixel centres on a shared edge are drawn by both faces (no cracks)
    inside = (w0 >= -1e-7) & (w1 >= -1e-7) & (w2 >= -1e-7)
    if inside.any():
        w0, w1, w2, f, px, py = w0[inside], w1[inside], w2[inside], f[inside], px[inside], py[inside]
        _keep_nearest(fv, f, py * width + px, (w0, w1, w2), depth, face_id, bary)


def _keep_nearest(
    fv: _FaceVertices,
    f: NDArray[np.int64],
    pix: NDArray[np.int64],
    w: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    depth: NDArray[np.float64],
    face_id: NDArray[np.int64],
    bary: NDArray[np.float64],
) -> None:
    """Depth-test fragments (face `f`, flat pixel `pix`, screen barycentrics `w`): per pixel the nearest,
    written where it is nearer than the z-buffer, with perspective-correct barycentrics."""
    w0, w1, w2 = w
    iz = w0 / fv.z0[f] + w1 / fv.z1[f] + w2 / fv.z2[f]
    zz = 1.0 / iz
    # nearest candidate per pixel: sort by (pixel, depth), keep the first of each pixel
    order = np.lexsort((zz, pix))
    pix_s = pix[order]
    firsts = order[np.r_[True, pix_s[1:] != pix_s[:-1]]]
    pf, zf = pix[firsts], zz[firsts]
    better = zf < depth[pf]
    sel_i = firsts[better]
    pf = pf[better]
    depth[pf] = zz[sel_i]
    face_id[pf] = f[sel_i]
    # perspective-correct barycentrics: (w_i / z_i) / Σ (w_j / z_j)
    fi = f[sel_i]
    bary[pf, 0] = w0[sel_i] / fv.z0[fi] * zz[sel_i]
    bary[pf, 1] = w1[sel_i] / fv.z1[fi] * zz[sel_i]
    bary[pf, 2] = w2[sel_i] / fv.z2[fi] * zz[sel_i]
