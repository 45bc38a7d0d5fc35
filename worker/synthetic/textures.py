"""Procedural textures for the synthetic street, in numpy (float32 RGB(A) in [0, 1], row 0 = top).

Every texture is a pure function of its arguments and the `numpy.random.Generator` passed in, so a
scene is reproducible from its seed. Textures carry enough high-frequency detail for SIFT and ZNCC
(brick courses, plaster grain, window frames, paving joints) except where a blank wall patch is asked
for: those stay almost uniform on purpose, as real blank walls do.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]


def fractal_noise(
    h: int,
    w: int,
    rng: np.random.Generator,
    base_cells: float = 4.0,
    octaves: int = 5,
    persistence: float = 0.55,
) -> F32:
    """(h, w) fractal value noise in roughly [-1, 1]: octaves of bicubically upsampled random grids.

    `base_cells` is the number of noise cells across the larger side at the coarsest octave.
    """
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    cells = base_cells
    for _ in range(octaves):
        gh = max(2, int(round(cells * h / max(h, w))) + 2)
        gw = max(2, int(round(cells * w / max(h, w))) + 2)
        grid = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
        cells *= 2.0
        if cells > max(h, w):
            break
    return (out / total).astype(np.float32)


def _grain(h: int, w: int, rng: np.random.Generator) -> F32:
    """Per-texel grain in [-1, 1], slightly blurred so it survives JPEG and mipmapping."""
    g = rng.uniform(-1.0, 1.0, (h, w)).astype(np.float32)
    return np.asarray(cv2.GaussianBlur(g, (0, 0), 0.7), np.float32)


def plaster(
    h: int, w: int, rng: np.random.Generator, colour: NDArray[np.float64], amplitude: float = 0.10
) -> F32:
    """(h, w, 3) plaster: base colour with stains (low frequency) and grain (high frequency)."""
    stains = fractal_noise(h, w, rng, base_cells=3.0, octaves=4)
    grain = _grain(h, w, rng)
    fine = fractal_noise(h, w, rng, base_cells=max(h, w) / 24.0, octaves=3)
    shade = 1.0 + amplitude * (0.9 * stains + 0.6 * grain + 0.8 * fine)
    return np.clip(colour[None, None, :].astype(np.float32) * shade[..., None], 0.0, 1.0)


def brick(
    h: int, w: int, rng: np.random.Generator, colour: NDArray[np.float64], texels_per_metre: float
) -> F32:
    """(h, w, 3) running-bond brick wall: 0.25 × 0.075 m bricks, 1 cm mortar, per-brick colour jitter."""
    bw, bh = 0.25 * texels_per_metre, 0.075 * texels_per_metre
    mortar = max(1.0, 0.012 * texels_per_metre)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    row = np.floor(yy / bh)
    xs = xx + (row % 2) * 0.5 * bw
    col = np.floor(xs / bw)
    fy, fx = yy - row * bh, xs - col * bw
    is_mortar = (fy < mortar) | (fx < mortar)
    n_rows, n_cols = int(row.max()) + 1, int(col.max()) + 2
    jitter = rng.normal(0.0, 0.09, (n_rows, n_cols, 3)).astype(np.float32)
    bright = rng.normal(0.0, 0.10, (n_rows, n_cols)).astype(np.float32)
    ri, ci = row.astype(np.int32), col.astype(np.int32)
    brick_col = (
        colour[None, None, :].astype(np.float32) * (1.0 + bright[ri, ci])[..., None] + 0.3 * jitter[ri, ci]
    )
    grain = _grain(h, w, rng)[..., None]
    brick_col = brick_col * (1.0 + 0.10 * grain)
    mortar_col = np.array([0.72, 0.70, 0.66], np.float32) * (1.0 + 0.08 * grain)
    out = np.where(is_mortar[..., None], mortar_col, brick_col)
    dirt = fractal_noise(h, w, rng, base_cells=3.0, octaves=3)[..., None]
    return np.clip(out * (1.0 + 0.12 * dirt), 0.0, 1.0).astype(np.float32)


def _rect(img: F32, x0: float, y0: float, x1: float, y1: float, value: NDArray[Any]) -> None:
    """Paint the texel rectangle [x0, x1) × [y0, y1) (texel units, clipped) with `value` (broadcast)."""
    h, w = img.shape[:2]
    a, b = int(max(0, round(x0))), int(min(w, round(x1)))
    c, d = int(max(0, round(y0))), int(min(h, round(y1)))
    if a < b and c < d:
        img[c:d, a:b] = value if np.ndim(value) < 2 else value[: d - c, : b - a]


def window(
    img: F32,
    rng: np.random.Generator,
    x0: float,
    y0: float,
    ww: float,
    wh: float,
    tpm: float,
    frame_colour: NDArray[np.float64],
) -> None:
    """Paint one window (texel box x0, y0, ww × wh, top-left origin) with frame, mullions, glass and sill."""
    fr = max(2.0, 0.08 * tpm)
    _rect(img, x0 - fr, y0 - fr, x0 + ww + fr, y0 + wh + fr, frame_colour.astype(np.float32) * 0.75)  # reveal
    _rect(img, x0, y0, x0 + ww, y0 + wh, frame_colour.astype(np.float32))
    gx0, gy0, gw, gh = x0 + fr, y0 + fr, ww - 2 * fr, wh - 2 * fr
    if gw <= 2 or gh <= 2:
        return
    ih, iw = int(round(gh)), int(round(gw))
    # glass: dark, with a diagonal sky reflection and a curtain on some windows
    yy, xx = np.mgrid[0:ih, 0:iw].astype(np.float32)
    refl = 0.5 + 0.5 * np.sin((xx * 0.6 + yy) / max(ih, 1) * rng.uniform(2.0, 5.0) + rng.uniform(0, 6.3))
    base = np.float32(rng.uniform(0.10, 0.22)) + np.array([0.0, 0.02, 0.05], np.float32)
    glass = base[None, None, :] + 0.10 * refl[..., None] + 0.03 * _grain(ih, iw, rng)[..., None]
    if rng.random() < 0.4:  # curtain: a light, folded panel covering part of the glass
        cw = int(iw * rng.uniform(0.3, 0.6))
        folds = 0.8 + 0.2 * np.sin(xx[:, :cw] * rng.uniform(0.5, 1.2))
        tint = rng.uniform(0.55, 0.9, 3).astype(np.float32)
        glass[:, :cw] = tint[None, None, :] * folds[..., None]
    _rect(img, gx0, gy0, gx0 + iw, gy0 + ih, np.clip(glass, 0, 1).astype(np.float32))
    # mullion cross
    mw = max(1.0, 0.04 * tpm)
    _rect(img, gx0 + gw / 2 - mw / 2, gy0, gx0 + gw / 2 + mw / 2, gy0 + gh, frame_colour.astype(np.float32))
    _rect(
        img,
        gx0,
        gy0 + gh * 0.35 - mw / 2,
        gx0 + gw,
        gy0 + gh * 0.35 + mw / 2,
        frame_colour.astype(np.float32),
    )
    # sill
    _rect(
        img,
        x0 - 2 * fr,
        y0 + wh + fr,
        x0 + ww + 2 * fr,
        y0 + wh + 2.2 * fr,
        np.array([0.80, 0.78, 0.74], np.float32),
    )


def facade(
    width_m: float, height_m: float, tpm: float, rng: np.random.Generator, *, windows: bool, blank_patch: bool
) -> F32:
    """(h, w, 3) texture of one building front, `width_m` × `height_m` metres at `tpm` texels/metre.

    Brick or plaster base, string courses between floors, a grid of windows (3 m floors), a door, and
    optionally a blank patch: a window-less plaster panel with almost no texture.
    """
    h, w = max(8, int(round(height_m * tpm))), max(8, int(round(width_m * tpm)))
    if rng.random() < 0.45:
        img = brick(h, w, rng, rng.choice([[0.55, 0.27, 0.20], [0.62, 0.40, 0.30], [0.45, 0.30, 0.25]]), tpm)
    else:
        tone = rng.choice([[0.85, 0.80, 0.68], [0.78, 0.74, 0.70], [0.86, 0.72, 0.58], [0.70, 0.74, 0.72]])
        img = plaster(h, w, rng, np.asarray(tone), amplitude=0.16)
    floor_h = 3.0 * tpm
    n_floors = max(1, int(height_m // 3.0))
    frame = np.asarray(rng.choice([[0.92, 0.92, 0.90], [0.30, 0.22, 0.16], [0.20, 0.28, 0.22]]))
    for f in range(1, n_floors + 1):  # string courses
        y = h - f * floor_h
        _rect(
            img,
            0,
            y - 0.12 * tpm,
            w,
            y,
            np.array([0.80, 0.78, 0.73], np.float32) * (1 + 0.05 * rng.standard_normal()),
        )
    blank = None
    if blank_patch:
        bw_m = min(width_m * 0.5, rng.uniform(2.5, 4.5))
        bx = rng.uniform(0.1, 0.9) * (width_m - bw_m)
        blank = (bx * tpm, (bx + bw_m) * tpm)
    if windows:
        n_cols = max(1, int(width_m // 2.6))
        pitch = w / n_cols
        ww, wh = 1.1 * tpm, 1.6 * tpm
        for f in range(n_floors):
            y_top = h - (f + 1) * floor_h + 0.7 * tpm
            for c in range(n_cols):
                x0 = c * pitch + (pitch - ww) / 2
                if blank is not None and x0 + ww > blank[0] and x0 < blank[1]:
                    continue
                if f == 0 and c == n_cols // 2:  # door
                    _rect(
                        img,
                        x0 - 0.1 * tpm,
                        h - 2.3 * tpm,
                        x0 + ww + 0.1 * tpm,
                        h,
                        np.array([0.35, 0.22, 0.14], np.float32)
                        * (1 + 0.1 * _grain(int(2.3 * tpm) + 1, int(ww + 0.2 * tpm) + 1, rng)[..., None]),
                    )
                    continue
                window(img, rng, x0, y_top, ww, wh, tpm, frame)
    if blank is not None:  # plain panel on top of everything: the low-texture region
        tone = np.asarray(rng.choice([[0.84, 0.82, 0.78], [0.76, 0.78, 0.80]]))
        ph = h if rng.random() < 0.5 else int(h * 0.6)
        panel = plaster(ph, int(blank[1] - blank[0]) + 1, rng, tone, amplitude=0.015)
        _rect(img, blank[0], h - ph, blank[1], h, panel)
    return img


def ground(width_m: float, depth_m: float, sidewalk_m: float, tpm: float, rng: np.random.Generator) -> F32:
    """(h, w, 3) ground texture: rows run from the far side (row 0, y = y_max) toward the cameras.

    The first `sidewalk_m` metres (next to the façade) are paving slabs, then a kerb, then asphalt.
    """
    h, w = max(8, int(round(depth_m * tpm))), max(8, int(round(width_m * tpm)))
    asphalt = plaster(h, w, rng, np.asarray([0.33, 0.33, 0.34]), amplitude=0.25)
    speckle = rng.random((h, w)) < 0.03
    asphalt[speckle] *= 1.6
    out = asphalt
    sw = int(round(sidewalk_m * tpm))
    if sw > 0:
        slab = 0.5 * tpm
        yy, xx = np.mgrid[0:sw, 0:w].astype(np.float32)
        ri, ci = np.floor(yy / slab).astype(np.int32), np.floor(xx / slab).astype(np.int32)
        tone = rng.normal(0.0, 0.05, (ri.max() + 1, ci.max() + 1)).astype(np.float32)
        paving = plaster(sw, w, rng, np.asarray([0.62, 0.60, 0.57]), amplitude=0.12)
        paving *= (1.0 + tone[ri, ci])[..., None]
        joint = ((yy % slab) < max(1.0, 0.015 * tpm)) | ((xx % slab) < max(1.0, 0.015 * tpm))
        paving[joint] *= 0.6
        out[:sw] = paving
        kerb = max(2, int(0.15 * tpm))
        out[sw : sw + kerb] = plaster(kerb, w, rng, np.asarray([0.72, 0.72, 0.70]), amplitude=0.08)
    # a faded lane marking keeps the asphalt from being one big texture-poor plane
    lane = sw + int(3.5 * tpm)
    if lane + int(0.12 * tpm) < h:
        yy, xx = np.mgrid[0 : int(0.12 * tpm), 0:w]
        dash = ((xx / tpm) % 4.0) < 2.0
        out[lane : lane + yy.shape[0]][dash] = out[lane : lane + yy.shape[0]][dash] * 0.3 + 0.6
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def leaf_atlas(size: int, rng: np.random.Generator) -> F32:
    """(size, size, 4) RGBA leaf: an elliptic, veined leaf with alpha 0 outside (for alpha testing)."""
    yy, xx = (np.mgrid[0:size, 0:size].astype(np.float32) + 0.5) / size * 2.0 - 1.0
    r = (xx / 0.55) ** 2 + (yy / 0.95) ** 2
    alpha = (r < 1.0).astype(np.float32)
    vein = np.exp(-((xx / 0.04) ** 2)) * 0.25
    shade = 0.75 + 0.25 * fractal_noise(size, size, rng, base_cells=4, octaves=3)
    rgb = np.stack([0.75 * shade, 1.0 * shade, 0.55 * shade], axis=-1) * (1.0 - vein[..., None])
    return np.concatenate([np.clip(rgb, 0, 1), alpha[..., None]], axis=-1).astype(np.float32)


def car_atlas(size: int, rng: np.random.Generator) -> F32:
    """(size, size, 3) atlas for cars and poles: rows [0, .45) paint, [.5, .7) glass, [.75, 1) rubber.

    Paint is near-white (tinted per car by vertex colour), with panel seams and fine grain.
    """
    img = np.zeros((size, size, 3), np.float32)
    p = int(0.45 * size)
    paint = plaster(p, size, rng, np.asarray([0.9, 0.9, 0.9]), amplitude=0.05)
    for x in rng.uniform(0.15, 0.85, 3):
        paint[:, int(x * size)] *= 0.55
    paint[int(0.55 * p) : int(0.55 * p) + 2] *= 0.6
    img[:p] = paint
    g0, g1 = int(0.5 * size), int(0.7 * size)
    yy = np.linspace(0, 1, g1 - g0, dtype=np.float32)[:, None]
    img[g0:g1] = (0.12 + 0.18 * yy + 0.04 * _grain(g1 - g0, size, rng))[..., None] * np.array(
        [0.9, 1.0, 1.1], np.float32
    )
    r0 = int(0.75 * size)
    img[r0:] = plaster(size - r0, size, rng, np.asarray([0.10, 0.10, 0.11]), amplitude=0.3)
    img[p:g0] = img[p - 1]
    img[g1:r0] = img[g1 - 1]
    return np.clip(img, 0, 1)


def bark(h: int, w: int, rng: np.random.Generator) -> F32:
    """(h, w, 3) bark: vertical streaks of brown."""
    streak = cv2.resize(
        rng.uniform(-1, 1, (4, w // 2 + 2)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC
    )
    base = plaster(h, w, rng, np.asarray([0.32, 0.24, 0.17]), amplitude=0.2)
    return np.clip(base * (1.0 + 0.3 * streak[..., None]), 0, 1).astype(np.float32)
