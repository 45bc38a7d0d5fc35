"""Pass 1, raster part (numpy): draw one input image's warped superpixel grids into a camera layer.

Mirrors the GL warp pass (`gl/shaders/warp.vert`, `warp.frag`) rule for rule:
- a triangle covers the pixel centres (integers) inside or on its edges;
- the texture coordinate (source pixel) is the barycentric interpolation of the rest vertex positions;
- matte: a fragment is kept when the source label at round(uv) is the triangle's superpixel (interior)
  or that superpixel is listed in the matte-extension map there (soft matte); extension fragments are
  depth-tested at depth·(1 + push) so they only fill cracks;
- depth test: the nearest (smallest tested depth) kept fragment wins;
- colour: bilinear sample of the photo at uv (edge clamped), stored as 8-bit (as the GL RGBA8 target);
- code: the winning superpixel's layer code (render.layer_codes).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from render.layer_codes import LAYER_CORRESPONDENCE, LAYER_COVERED, LAYER_SYNTHESIZED
from render.warp_geometry import ImageGeometry, WarpedImage

MAX_FRAGMENTS = 2_000_000
"""Candidate fragments processed per chunk (memory bound)."""


@dataclass
class CameraLayer:
    """What the warp pass leaves for one input camera (the GL per-camera target)."""

    color: NDArray[np.float32]
    """(H, W, 3) in [0, 1], multiples of 1/255."""
    code: NDArray[np.uint8]
    """(H, W): 0 = not covered, else the layer code of the winning superpixel (render.layer_codes:
    LAYER_COVERED + LAYER_SYNTHESIZED·synthesized + LAYER_CORRESPONDENCE·has_correspondence)."""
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
    zbuffer = _ZBuffer.empty(width * height)
    tri = geom.triangles[warped.keep[geom.triangle_sp]]
    tri_sp = geom.triangle_sp[warped.keep[geom.triangle_sp]]
    if len(tri):
        screen = _screen_triangles(warped.positions, tri, tri_sp, width, height)
        for sel in _fragment_chunks(screen.count):
            fragments = _inside_fragments(screen, sel)
            pix, z, uv, s = _matte_test(screen, fragments, geom, warped, labels, depth_push, width)
            if len(pix) == 0:
                continue
            zbuffer.keep_nearest(pix, z, uv, s)
    return _camera_layer(zbuffer, geom, warped, photo, width, height)


@dataclass
class _ZBuffer:
    """Per output pixel (flattened, row-major): the nearest kept fragment so far."""

    depth: NDArray[np.float64]
    """(N,) tested depth; +inf where nothing was kept."""
    uv: NDArray[np.float64]
    """(N, 2) source-photo position of the fragment."""
    sp: NDArray[np.int64]
    """(N,) superpixel of the fragment; −1 where nothing was kept."""

    @classmethod
    def empty(cls, n_pix: int) -> _ZBuffer:
        """A cleared z-buffer of `n_pix` pixels."""
        return cls(np.full(n_pix, np.inf), np.zeros((n_pix, 2)), np.full(n_pix, -1, np.int64))

    def keep_nearest(
        self,
        pix: NDArray[np.int64],
        z: NDArray[np.float64],
        uv: NDArray[np.float64],
        s: NDArray[np.int64],
    ) -> None:
        """Depth-test fragments (pixel, depth, uv, superpixel): per pixel the nearest one, and only
        where it is nearer than what the buffer holds (ties: the earlier fragment stays, as GL "<")."""
        order = np.lexsort((z, pix))
        first = np.ones(len(order), bool)
        first[1:] = pix[order[1:]] != pix[order[:-1]]
        win = order[first]
        wp = pix[win]
        better = z[win] < self.depth[wp]
        wp, win = wp[better], win[better]
        self.depth[wp] = z[win]
        self.uv[wp] = uv[win]
        self.sp[wp] = s[win]


@dataclass
class _ScreenTriangles:
    """The kept triangles of one warped image in the novel view, with their pixel bounding boxes."""

    tri: NDArray[np.int32]
    """(T, 3) vertex indices."""
    tri_sp: NDArray[np.int32]
    """(T,) superpixel of each triangle."""
    p0: NDArray[np.float64]
    """(T, 2) first vertex, novel-view pixels (p1, p2: the others)."""
    p1: NDArray[np.float64]
    p2: NDArray[np.float64]
    x0: NDArray[np.float64]
    """(T,) first pixel column of the bounding box (y0: first row)."""
    y0: NDArray[np.float64]
    bw: NDArray[np.int64]
    """(T,) bounding-box width, pixels (0 when empty)."""
    area: NDArray[np.float64]
    """(T,) twice the signed area (the barycentric denominator)."""
    count: NDArray[np.int64]
    """(T,) candidate pixels of the bounding box; 0 for an empty box or a degenerate triangle."""


def _screen_triangles(
    positions: NDArray[np.float32],
    tri: NDArray[np.int32],
    tri_sp: NDArray[np.int32],
    width: int,
    height: int,
) -> _ScreenTriangles:
    """Screen-space vertices and the clipped pixel-centre bounding boxes of `tri` over `positions`."""
    P = positions.astype(np.float64)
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
    # near-zero-area triangles get no candidates: their barycentric weights would divide by ~0
    count = np.where(np.abs(area) > 1e-12, bw * bh, 0)
    return _ScreenTriangles(tri, tri_sp, p0, p1, p2, x0, y0, bw, area, count)


def _fragment_chunks(count: NDArray[np.int64]) -> Iterator[NDArray[np.int64]]:
    """Consecutive ranges of triangle indices with at most MAX_FRAGMENTS candidate pixels in all (at
    least one triangle each, so a huge triangle still gets drawn); ranges without candidates are skipped."""
    cum = np.cumsum(count)
    start = 0
    while start < len(count):
        base = cum[start - 1] if start else 0
        stop = max(int(np.searchsorted(cum, base + MAX_FRAGMENTS, side="right")), start + 1)
        sel = np.arange(start, stop)
        start = stop
        if count[sel].sum() == 0:
            continue
        yield sel


@dataclass
class _Fragments:
    """Pixel centres inside (or on an edge of) a triangle, one row per (triangle, pixel)."""

    t: NDArray[np.int64]
    """(F,) index into the `_ScreenTriangles`."""
    px: NDArray[np.float64]
    """(F,) pixel column (py: row)."""
    py: NDArray[np.float64]
    w0: NDArray[np.float64]
    """(F,) barycentric weight of the triangle's first vertex (w1, w2: the others)."""
    w1: NDArray[np.float64]
    w2: NDArray[np.float64]


def _inside_fragments(screen: _ScreenTriangles, sel: NDArray[np.int64]) -> _Fragments:
    """The pixel centres of the bounding boxes of triangles `sel` that lie inside or on an edge."""
    cnt = screen.count[sel]
    t = np.repeat(sel, cnt)
    local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    px = screen.x0[t] + local % screen.bw[t]
    py = screen.y0[t] + local // screen.bw[t]
    a0, a1, a2 = screen.p0[t], screen.p1[t], screen.p2[t]
    inv = 1.0 / screen.area[t]
    w0 = ((a1[:, 0] - px) * (a2[:, 1] - py) - (a1[:, 1] - py) * (a2[:, 0] - px)) * inv
    w1 = ((a2[:, 0] - px) * (a0[:, 1] - py) - (a2[:, 1] - py) * (a0[:, 0] - px)) * inv
    w2 = 1.0 - w0 - w1
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
    return _Fragments(t[inside], px[inside], py[inside], w0[inside], w1[inside], w2[inside])


def _matte_test(
    screen: _ScreenTriangles,
    fragments: _Fragments,
    geom: ImageGeometry,
    warped: WarpedImage,
    labels: NDArray[np.int32],
    depth_push: float,
    width: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """The fragments the matte keeps (see the module docstring), as (flat pixel index, tested depth,
    source-photo uv, superpixel)."""
    t, px, py = fragments.t, fragments.px, fragments.py
    rt = screen.tri[t]
    uv = (
        fragments.w0[:, None] * geom.rest[rt[:, 0]]
        + fragments.w1[:, None] * geom.rest[rt[:, 1]]
        + fragments.w2[:, None] * geom.rest[rt[:, 2]]
    )
    Hs, Ws = labels.shape
    tx = np.clip(np.floor(uv[:, 0] + 0.5), 0, Ws - 1).astype(np.int64)
    ty = np.clip(np.floor(uv[:, 1] + 0.5), 0, Hs - 1).astype(np.int64)
    s = screen.tri_sp[t].astype(np.int64)
    interior = labels[ty, tx] == s
    extension = ~interior & np.any(geom.ext[ty, tx] == s[:, None], axis=1)
    kept = interior | extension
    # extension fragments are pushed back so that they only fill cracks between superpixels
    z = warped.sp_depth[s] * np.where(extension, 1.0 + depth_push, 1.0)
    pix = (py * width + px).astype(np.int64)[kept]
    return pix, z[kept], uv[kept], s[kept]


def _camera_layer(
    zbuffer: _ZBuffer,
    geom: ImageGeometry,
    warped: WarpedImage,
    photo: NDArray[np.uint8],
    width: int,
    height: int,
) -> CameraLayer:
    """The layer of the z-buffer's winners: 8-bit colour, layer code, novel-view depth."""
    n_pix = width * height
    covered = zbuffer.sp >= 0
    color = np.zeros((n_pix, 3), np.float32)
    if covered.any():
        # rounded half up to 8 bits, as the GL RGBA8-style layer stores it
        color[covered] = np.floor(bilinear(photo, zbuffer.uv[covered]) * 255.0 + 0.5) / 255.0
    code = np.zeros(n_pix, np.uint8)
    spc = zbuffer.sp[covered]
    code[covered] = (
        LAYER_COVERED
        + LAYER_SYNTHESIZED * geom.synthesized[spc]
        + LAYER_CORRESPONDENCE * geom.correspondence[spc]
    )
    depth = np.zeros(n_pix, np.float32)
    depth[covered] = warped.sp_depth[spc]
    return CameraLayer(
        color=color.reshape(height, width, 3),
        code=code.reshape(height, width),
        depth=depth.reshape(height, width),
    )
