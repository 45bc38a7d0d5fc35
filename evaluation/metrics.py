"""Image quality metrics for render evaluation: PSNR and SSIM (scikit-image), over all pixels and
over the pixels a render actually covered, and coverage.

Conventions: images are (H, W, 3) RGB, uint8 (0–255) or float (0–1). A pixel is "covered" when the
renderer wrote a colour from an input photo there (not a hole, not hole-filled background). Metrics
"over covered pixels" compare only those pixels; "over all pixels" compares everything, uncovered
pixels included as they were rendered (black, or hole-filled), which penalises holes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from skimage.metrics import structural_similarity

PSNR_CAP_DB = 100.0
"""PSNR of identical images (infinite in theory) is reported as this value so that means stay finite."""


@dataclass(frozen=True)
class ImageScores:
    """Scores of one rendered image against its ground truth. PSNR in dB, SSIM in [−1, 1]."""

    psnr: float
    ssim: float
    psnr_covered: float
    ssim_covered: float
    coverage: float
    """Fraction of pixels covered, in [0, 1]."""

    def as_dict(self) -> dict[str, float]:
        return {
            "psnr": self.psnr,
            "ssim": self.ssim,
            "psnr_covered": self.psnr_covered,
            "ssim_covered": self.ssim_covered,
            "coverage": self.coverage,
        }


def to_float(img: NDArray[np.generic]) -> NDArray[np.float64]:
    """uint8 (0–255) or float (0–1) image → float64 in [0, 1], non-finite values set to 0."""
    a = np.asarray(img)
    out = a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)
    return np.clip(np.nan_to_num(out, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)


def psnr(
    rendered: NDArray[np.generic], truth: NDArray[np.generic], mask: NDArray[np.bool_] | None = None
) -> float:
    """PSNR in dB (peak 1.0) over all pixels or over `mask` (H, W). NaN when the mask is empty."""
    a, b = to_float(rendered), to_float(truth)
    _check_shapes(a, b)
    diff2 = (a - b) ** 2
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if not m.any():
            return float("nan")
        mse = float(diff2[m].mean())
    else:
        mse = float(diff2.mean())
    if mse <= 10.0 ** (-PSNR_CAP_DB / 10.0):
        return PSNR_CAP_DB
    return float(-10.0 * math.log10(mse))


def ssim(
    rendered: NDArray[np.generic], truth: NDArray[np.generic], mask: NDArray[np.bool_] | None = None
) -> float:
    """Mean SSIM (scikit-image, 7×7 Gaussian-free window, colour channels averaged) over all pixels
    or over `mask` (the mean of the SSIM map inside the mask). NaN when the mask is empty."""
    a, b = to_float(rendered), to_float(truth)
    _check_shapes(a, b)
    if min(a.shape[:2]) < 7:
        raise ValueError(f"SSIM needs images of at least 7×7 pixels, got {a.shape[1]}×{a.shape[0]}")
    _, smap = structural_similarity(a, b, channel_axis=2 if a.ndim == 3 else None, data_range=1.0, full=True)
    if smap.ndim == 3:
        smap = smap.mean(axis=2)
    if mask is None:
        return float(smap.mean())
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return float("nan")
    return float(smap[m].mean())


def score_image(
    rendered: NDArray[np.generic], truth: NDArray[np.generic], covered: NDArray[np.bool_]
) -> ImageScores:
    """All scores of one render. `covered` is the (H, W) mask of pixels the render covered."""
    cov = np.asarray(covered, dtype=bool)
    return ImageScores(
        psnr=psnr(rendered, truth),
        ssim=ssim(rendered, truth),
        psnr_covered=psnr(rendered, truth, cov),
        ssim_covered=ssim(rendered, truth, cov),
        coverage=float(cov.mean()) if cov.size else 0.0,
    )


def mean_scores(rows: list[dict[str, float]], keys: tuple[str, ...]) -> dict[str, float]:
    """Mean of each key over rows, ignoring NaN (e.g. covered-pixel scores of an empty render)."""
    out: dict[str, float] = {}
    for k in keys:
        vals = np.array([r[k] for r in rows if k in r], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        out[k] = float(vals.mean()) if len(vals) else float("nan")
    return out


def _check_shapes(a: NDArray[np.float64], b: NDArray[np.float64]) -> None:
    if a.shape != b.shape:
        raise ValueError(
            f"rendered image {a.shape} and ground truth {b.shape} differ in size: render at the "
            "ground truth's resolution"
        )
