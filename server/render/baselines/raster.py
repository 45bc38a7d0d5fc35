"""A numpy triangle rasteriser with a z-buffer, for the reference (CPU) path of the baselines.

Conventions follow proto.cameras: pixel centres at integer coordinates, depth = camera z (> 0).
Interpolation is perspective-correct: 1/z and attribute/z are linear in screen space. Edges shared by
two triangles may be written by both (the z-buffer keeps one), so meshes rasterise without cracks.
"""

from __future__ import annotations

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
    p0, p1, p2 = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    z0, z1, z2 = z[faces[:, 0]], z[faces[:, 1]], z[faces[:, 2]]
    ok = (
        np.isfinite(p0).all(1)
        & np.isfinite(p1).all(1)
        & np.isfinite(p2).all(1)
        & (z0 > near)
        & (z1 > near)
        & (z2 > near)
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
        return
    x_lo = np.clip(x_lo[idx], 0, width - 1).astype(np.int64)
    x_hi = np.clip(x_hi[idx], 0, width - 1).astype(np.int64)
    y_lo = np.clip(y_lo[idx], 0, height - 1).astype(np.int64)
    y_hi = np.clip(y_hi[idx], 0, height - 1).astype(np.int64)
    bw = x_hi - x_lo + 1
    n_cand = bw * (y_hi - y_lo + 1)
    keep = n_cand > 0
    idx, x_lo, y_lo, bw, n_cand = idx[keep], x_lo[keep], y_lo[keep], bw[keep], n_cand[keep]
    inv_area = 1.0 / area[idx]
    # process faces in groups whose candidate count fits one chunk
    ends = np.cumsum(n_cand)
    start = 0
    while start < len(idx):
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + _CHUNK, side="right"))
        stop = max(stop, start + 1)
        sel = slice(start, stop)
        counts = n_cand[sel]
        f_local = np.repeat(np.arange(start, stop), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        off = np.arange(int(counts.sum()), dtype=np.int64) - first
        px = x_lo[f_local] + off % bw[f_local]
        py = y_lo[f_local] + off // bw[f_local]
        f = idx[f_local]
        a, b, c = p0[f], p1[f], p2[f]
        # barycentric coordinates from edge functions (screen space)
        w0 = ((b[:, 0] - px) * (c[:, 1] - py) - (b[:, 1] - py) * (c[:, 0] - px)) * inv_area[f_local]
        w1 = ((c[:, 0] - px) * (a[:, 1] - py) - (c[:, 1] - py) * (a[:, 0] - px)) * inv_area[f_local]
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-7) & (w1 >= -1e-7) & (w2 >= -1e-7)
        if inside.any():
            w0, w1, w2, f, px, py = w0[inside], w1[inside], w2[inside], f[inside], px[inside], py[inside]
            iz = w0 / z0[f] + w1 / z1[f] + w2 / z2[f]
            zz = 1.0 / iz
            pix = py * width + px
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
            bary[pf, 0] = w0[sel_i] / z0[fi] * zz[sel_i]
            bary[pf, 1] = w1[sel_i] / z1[fi] * zz[sel_i]
            bary[pf, 2] = w2[sel_i] / z2[fi] * zz[sel_i]
        start = stop
