"""Pass 3: Poisson hole filling (membrane interpolation, Δu = 0 in holes, u = image elsewhere).

Multigrid (a full-multigrid-style cascade, coarse to fine), the same algorithm as the GL passes
(`render.gl.passes`, shaders `gl/shaders/poisson_*.frag`), step for step:

1. restrict: level l+1 has size ((w+1)//2, (h+1)//2); a coarse texel is the mean of its known fine
   children (children outside the image count as absent); it is known iff one child is;
2. coarsest level (at most `MIN_SIZE` px per side, or `levels` levels): holes start at 0 and get
   `coarse_iterations` Jacobi sweeps;
3. prolong: a hole pixel of level l starts from the bilinear interpolation of level l+1 at
   ((x + ½)/2 − ½, (y + ½)/2 − ½) (indices clamped to the image), then `iterations` Jacobi sweeps;
4. Jacobi: a hole pixel becomes the mean of its in-image 4-neighbours of the previous sweep; known
   pixels never change.

Arrays are float32 (H, W, C), as on the GPU.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
MIN_SIZE = 4


def pyramid_sizes(width: int, height: int, levels: int) -> list[tuple[int, int]]:
    """(w, h) of each level, finest first: halve (rounding up) while a side exceeds MIN_SIZE."""
    sizes = [(int(width), int(height))]
    while len(sizes) < max(1, levels) and max(sizes[-1]) > MIN_SIZE:
        w, h = sizes[-1]
        sizes.append(((w + 1) // 2, (h + 1) // 2))
    return sizes


def restrict(values: F32, known: NDArray[np.bool_]) -> tuple[F32, NDArray[np.bool_]]:
    """One level down: mean of the known 2×2 children, known where any child is."""
    h, w = known.shape
    H, W = (h + 1) // 2, (w + 1) // 2
    m = np.zeros((2 * H, 2 * W), np.float32)
    m[:h, :w] = known
    f = np.zeros((2 * H, 2 * W, values.shape[2]), np.float32)
    f[:h, :w] = values * known[:, :, None]
    msum = m.reshape(H, 2, W, 2).sum(axis=(1, 3))
    fsum = f.reshape(H, 2, W, 2, -1).sum(axis=(1, 3))
    out = np.where(msum[:, :, None] > 0, fsum / np.maximum(msum, 1.0)[:, :, None], 0.0).astype(np.float32)
    return out, msum > 0


def prolong(coarse: F32, width: int, height: int) -> F32:
    """Bilinear interpolation of `coarse` at the fine pixel centres (see the module docstring)."""
    Hc, Wc = coarse.shape[:2]

    def axis(n: int, nc: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
        c = (np.arange(n, dtype=np.float32) + 0.5) * 0.5 - 0.5
        i0 = np.floor(c)
        f = (c - i0).astype(np.float32)
        i0 = i0.astype(np.int64)
        return np.clip(i0, 0, nc - 1), np.clip(i0 + 1, 0, nc - 1), f

    x0, x1, fx = axis(width, Wc)
    y0, y1, fy = axis(height, Hc)
    top = coarse[y0][:, x0] * (1 - fx)[None, :, None] + coarse[y0][:, x1] * fx[None, :, None]
    bot = coarse[y1][:, x0] * (1 - fx)[None, :, None] + coarse[y1][:, x1] * fx[None, :, None]
    return (top * (1 - fy)[:, None, None] + bot * fy[:, None, None]).astype(np.float32)


def jacobi(u: F32, known: NDArray[np.bool_], iterations: int) -> F32:
    """`iterations` Jacobi sweeps of Δu = 0 on the holes (~known), known pixels fixed."""
    h, w = known.shape
    ones = np.pad(np.ones((h, w), np.float32), 1)
    count = ones[:-2, 1:-1] + ones[2:, 1:-1] + ones[1:-1, :-2] + ones[1:-1, 2:]
    hole = (~known) & (count > 0)
    for _ in range(iterations):
        p = np.pad(u, ((1, 1), (1, 1), (0, 0)))
        s = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:]
        u = np.where(hole[:, :, None], s / np.maximum(count, 1.0)[:, :, None], u).astype(np.float32)
    return u


def fill_holes(
    values: F32, known: NDArray[np.bool_], levels: int = 8, iterations: int = 4, coarse_iterations: int = 32
) -> F32:
    """`values` (H, W, C) with the pixels where `known` is false replaced by a smooth membrane."""
    values = np.asarray(values, np.float32)
    known = np.asarray(known, bool)
    h, w = known.shape
    sizes = pyramid_sizes(w, h, levels)
    vals, masks = [np.where(known[:, :, None], values, 0.0).astype(np.float32)], [known]
    for _ in sizes[1:]:
        v, m = restrict(vals[-1], masks[-1])
        vals.append(v)
        masks.append(m)
    u = jacobi(vals[-1], masks[-1], coarse_iterations)
    for lvl in range(len(sizes) - 2, -1, -1):
        lw, lh = sizes[lvl]
        init = prolong(u, lw, lh)
        u = np.where(masks[lvl][:, :, None], vals[lvl], init).astype(np.float32)
        u = jacobi(u, masks[lvl], iterations)
    return u
