"""Utilities shared by the baseline render modes (reference implementations, numpy/OpenCV).

Colours are float32 RGB in [0, 1] inside the baselines and uint8 in the returned `Frame`. Pixel
coordinates follow proto.cameras (centres at integers).
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from render import poisson
from render.types import Frame, RenderConfig

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


def pixel_grid(width: int, height: int) -> F64:
    """(H·W, 2) pixel centres (x, y), row-major."""
    ys, xs = np.mgrid[0:height, 0:width]
    return np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)


def sample_photo(photo: NDArray[np.uint8], uv: NDArray[np.floating]) -> tuple[F32, NDArray[np.bool_]]:
    """Bilinear colours (P, 3) in [0, 1] of `photo` (H, W, 3) at pixel positions `uv` (P, 2), and
    whether each position lies inside the photo (non-finite positions are outside)."""
    h, w = photo.shape[:2]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    inside = (
        np.isfinite(uv).all(1)
        & (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= w - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= h - 0.5)
    )
    out = np.zeros((len(uv), 3), np.float32)
    if not inside.any():
        return out, inside
    pts = uv[inside].astype(np.float32)
    # cv2.remap takes maps of at most 32767 columns: lay the points out as a tall image
    n = len(pts)
    cols = 1024
    rows = (n + cols - 1) // cols
    mx = np.full(rows * cols, -10.0, np.float32)
    my = np.full(rows * cols, -10.0, np.float32)
    mx[:n], my[:n] = pts[:, 0], pts[:, 1]
    vals = cv2.remap(
        photo,
        mx.reshape(rows, cols),
        my.reshape(rows, cols),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    out[inside] = vals.reshape(-1, 3)[:n].astype(np.float32) / 255.0
    return out, inside


def ray_angles(points: F64, center_a: F64, center_b: F64) -> F64:
    """(P,) angle (radians) at each world point between the rays towards two camera centres."""
    a = center_a[None, :] - points
    b = center_b[None, :] - points
    na = np.linalg.norm(a, axis=1)
    nb = np.linalg.norm(b, axis=1)
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-30)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def best_two_blend(colors: F32, penalty: F64, epsilon: float = 1e-3) -> tuple[F32, NDArray[np.bool_], F64]:
    """Blend per pixel the two candidates of lowest penalty, with the weights of the "ours" renderer
    (render.types.RenderConfig.blend_epsilon): w_i = (1 − p_i/p_3)/(p_i + ε), p_3 the third-best penalty
    (∞ when fewer than three candidates cover the pixel).

    colors (N, P, 3), penalty (N, P) with +inf where candidate n does not cover pixel p.
    Returns the blended colours (P, 3), the covered mask (P,) and the weights (N, P).
    """
    n, p = penalty.shape
    weights = np.zeros((n, p), np.float64)
    if n == 0:
        return np.zeros((p, 3), np.float32), np.zeros(p, bool), weights
    pen = np.where(np.isfinite(penalty), penalty, np.inf)
    order = np.argsort(pen, axis=0)
    cols = np.arange(p)
    p1 = pen[order[0], cols]
    p2 = pen[order[1], cols] if n > 1 else np.full(p, np.inf)
    p3 = pen[order[2], cols] if n > 2 else np.full(p, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio1 = np.where(np.isfinite(p3), p1 / p3, 0.0)
        ratio2 = np.where(np.isfinite(p3), p2 / p3, 0.0)
    w1 = np.where(
        np.isfinite(p1), np.maximum(1.0 - ratio1, 0.0) / (np.where(np.isfinite(p1), p1, 0) + epsilon), 0.0
    )
    w2 = np.where(
        np.isfinite(p2), np.maximum(1.0 - ratio2, 0.0) / (np.where(np.isfinite(p2), p2, 0) + epsilon), 0.0
    )
    # equal penalties p1 = p2 = p3 give zero weights: fall back to an even split of the best two
    total = w1 + w2
    tie = np.isfinite(p1) & (total <= 1e-12)
    w1 = np.where(tie, np.where(np.isfinite(p2), 0.5, 1.0), w1)
    w2 = np.where(tie, np.where(np.isfinite(p2), 0.5, 0.0), w2)
    total = np.maximum(w1 + w2, 1e-12)
    weights[order[0], cols] = w1 / total
    if n > 1:
        weights[order[1], cols] += w2 / total
    covered = np.isfinite(p1)
    rgb = np.einsum("np,npc->pc", weights.astype(np.float32), colors).astype(np.float32)
    rgb[~covered] = 0.0
    return rgb, covered, weights


def to_frame(
    rgb: F32,
    covered: NDArray[np.bool_],
    camera: Camera,
    stats: dict[str, Any],
    config: RenderConfig | None = None,
) -> Frame:
    """A Frame from float colours (H·W, 3) or (H, W, 3) in [0, 1] and the covered mask.

    With `config`, holes are filled by the same multigrid Poisson fill as "ours" (render.poisson,
    the config's levels/iterations), so "all pixels" metrics compare like with like; the covered-pixel
    metrics exclude them. Fills the standard stats (hole_fraction = uncovered fraction, holes_ran) plus
    "covered" (the (H, W) bool mask, used by evaluation) and "implementation": "reference"."""
    h, w = camera.height, camera.width
    img = np.clip(np.nan_to_num(np.asarray(rgb, np.float32).reshape(h, w, 3), nan=0.0), 0.0, 1.0)
    cov = np.asarray(covered, bool).reshape(h, w)
    out = dict(stats)
    hole_fraction = float(1.0 - cov.mean()) if cov.size else 1.0
    holes_ran = config is not None and 0.0 < hole_fraction < 1.0
    if holes_ran:
        assert config is not None
        t0 = time.perf_counter()
        img = np.clip(
            poisson.fill_holes(
                img, cov, config.poisson_levels, config.poisson_iterations, config.poisson_coarse_iterations
            ),
            0.0,
            1.0,
        )
        timings = dict(out.get("timings_ms") or {})
        timings["holes"] = (time.perf_counter() - t0) * 1e3
        out["timings_ms"] = timings
    out.setdefault("hole_fraction", hole_fraction)
    out["holes_ran"] = holes_ran
    out["implementation"] = "reference"
    out["covered"] = cov
    return Frame(rgb=(img * 255.0 + 0.5).astype(np.uint8), stats=out)


def camera_for_size(camera: Camera, max_side: int) -> Camera:
    """`camera` scaled so that its longer side is at most `max_side` pixels (unchanged if smaller)."""
    s = max(camera.width, camera.height)
    if s <= max_side:
        return camera
    f = max_side / s
    return camera.scaled(max(1, round(camera.width * f)), max(1, round(camera.height * f)))
