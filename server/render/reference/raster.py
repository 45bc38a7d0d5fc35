"""Pass 1, raster part (numpy): draw one input image's warped superpixel grids into a camera layer.

Mirrors the GL warp pass (`gl/shaders/warp.*.glsl`) rule for rule:
- a triangle covers the pixel centres (integers) inside or on its edges;
- the texture coordinate (source pixel) is the barycentric interpolation of the rest vertex positions;
- matte: a fragment is kept when the source label at round(uv) is the triangle's superpixel (interior)
  or that superpixel is listed in the matte-extension map there (soft matte); extension fragments are
  depth-tested at depth·(1 + push) so they only fill cracks;
- depth test: the nearest (smallest tested depth) kept fragment wins;
- colour: bilinear sample of the photo at uv (edge clamped), stored as 8-bit (as the GL RGBA8 target).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from server.render.reference.warp import ImageGeometry, WarpedImage

MAX_FRAGMENTS = 2_000_000
"""Candidate fragments processed per chunk (memory bound)."""


@dataclass
class CameraLayer:
    """What the warp pass leaves for one input camera (the GL per-camera target)."""

    color: NDArray[np.float32]
    """(H, W, 3) in [0, 1], multiples of 1/255."""
    code: NDArray[np.uint8]
    """(H, W): 0 = not covered, else 1 + 2·synthesized + 4·has_correspondence of the winning superpixel."""
    depth: NDArray[np.float32]
    """(H, W) novel-view depth of the winning superpixel's median depth point (0 where not covered)."""


def bilinear(photo: NDArray[np.uint8], uv: NDArray[np.float64]) -> NDArray[np.float32]:
    """(N, 3) bilinear samples in [0, 1] of `photo` at (N, 2) pixel positions (centres at integers),
    indices clamped to the image (GL CLAMP_TO_EDGE)."""
    H, W = photo.shape[:2]
    x, y = uv[:, 0], uv[:, 1]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0i, y0i = x0.astype(np.int64), y0.astype(np.int64)
    xa, xb = np.clip(x0i, 0, W - 1), np.clip(x0i + 1, 0, W - 1)
    ya, yb = np.clip(y0i, 0, H - 1), np.clip(y0i + 1, 0, H - 1)
    p = photo.astype(np.float32) / 255.0
    top = p[ya, xa] * (1 - fx) + p[ya, xb] * fx
    bot = p[yb, xa] * (1 - fx) + p[yb, xb] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)


def rasterize(
    geom: ImageGeometry,
    warped: WarpedImage,
    photo: NDArray[np.uint8],
    labels: NDArray[np.int32],
    width: int,
    height: int,
    depth_push: float,
) -> CameraLayer:
    """Draw the kept superpixels of one warped image into a (height, width) layer."""
    n_pix = width * height
    best = np.full(n_pix, np.inf)
    best_uv = np.zeros((n_pix, 2))
    best_sp = np.full(n_pix, -1, np.int64)
    tri = geom.triangles[warped.keep[geom.triangle_sp]]
    tri_sp = geom.triangle_sp[warped.keep[geom.triangle_sp]]
    if len(tri):
        P = warped.positions.astype(np.float64)
        p0, p1, p2 = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
        xs = np.stack([p0[:, 0], p1[:, 0], p2[:, 0]], 1)
        ys = np.stack([p0[:, 1], p1[:, 1], p2[:, 1]], 1)
        x0 = np.clip(np.ceil(xs.min(1)), 0, width)
        x1 = np.clip(np.floor(xs.max(1)), -1, width - 1)
        y0 = np.clip(np.ceil(ys.min(1)), 0, height)
        y1 = np.clip(np.floor(ys.max(1)), -1, height - 1)
        area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
        bw = np.maximum(x1 - x0 + 1, 0).astype(np.int64)
        bh = np.maximum(y1 - y0 + 1, 0).astype(np.int64)
        count = np.where(np.abs(area) > 1e-12, bw * bh, 0)
        ext = geom.ext
        Hs, Ws = labels.shape
        cum = np.cumsum(count)
        start = 0
        while start < len(tri):
            # chunk of triangles with at most MAX_FRAGMENTS candidate pixels (at least one triangle)
            base = cum[start - 1] if start else 0
            stop = max(int(np.searchsorted(cum, base + MAX_FRAGMENTS, side="right")), start + 1)
            sel = np.arange(start, stop)
            start = stop
            cnt = count[sel]
            if cnt.sum() == 0:
                continue
            t = np.repeat(sel, cnt)
            local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            px = x0[t] + local % bw[t]
            py = y0[t] + local // bw[t]
            a0, a1, a2 = p0[t], p1[t], p2[t]
            inv = 1.0 / area[t]
            w0 = ((a1[:, 0] - px) * (a2[:, 1] - py) - (a1[:, 1] - py) * (a2[:, 0] - px)) * inv
            w1 = ((a2[:, 0] - px) * (a0[:, 1] - py) - (a2[:, 1] - py) * (a0[:, 0] - px)) * inv
            w2 = 1.0 - w0 - w1
            inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
            t, px, py = t[inside], px[inside], py[inside]
            w0, w1, w2 = w0[inside], w1[inside], w2[inside]
            rt = tri[t]
            uv = (
                w0[:, None] * geom.rest[rt[:, 0]]
                + w1[:, None] * geom.rest[rt[:, 1]]
                + w2[:, None] * geom.rest[rt[:, 2]]
            )
            tx = np.clip(np.floor(uv[:, 0] + 0.5), 0, Ws - 1).astype(np.int64)
            ty = np.clip(np.floor(uv[:, 1] + 0.5), 0, Hs - 1).astype(np.int64)
            s = tri_sp[t].astype(np.int64)
            interior = labels[ty, tx] == s
            extension = ~interior & np.any(ext[ty, tx] == s[:, None], axis=1)
            kept = interior | extension
            z = warped.sp_depth[s] * np.where(extension, 1.0 + depth_push, 1.0)
            pix = (py * width + px).astype(np.int64)[kept]
            z, uv, s = z[kept], uv[kept], s[kept]
            if len(pix) == 0:
                continue
            order = np.lexsort((z, pix))
            first = np.ones(len(order), bool)
            first[1:] = pix[order[1:]] != pix[order[:-1]]
            win = order[first]
            wp = pix[win]
            better = z[win] < best[wp]
            wp, win = wp[better], win[better]
            best[wp] = z[win]
            best_uv[wp] = uv[win]
            best_sp[wp] = s[win]
    covered = best_sp >= 0
    color = np.zeros((n_pix, 3), np.float32)
    if covered.any():
        color[covered] = np.floor(bilinear(photo, best_uv[covered]) * 255.0 + 0.5) / 255.0
    code = np.zeros(n_pix, np.uint8)
    spc = best_sp[covered]
    code[covered] = 1 + 2 * geom.synthesized[spc] + 4 * geom.correspondence[spc]
    depth = np.zeros(n_pix, np.float32)
    depth[covered] = warped.sp_depth[spc]
    return CameraLayer(
        color=color.reshape(height, width, 3),
        code=code.reshape(height, width),
        depth=depth.reshape(height, width),
    )
