"""Superpixel colour descriptors: concatenated Lab histograms and the χ² distance between them.

A descriptor is the L, a and b histograms of a superpixel's pixels (`bins` bins each, OpenCV's 8-bit
Lab: every channel spans 0..255), concatenated into a (3·bins,) vector. Each channel's histogram is
normalised to sum 1/3, so a whole descriptor sums to 1 and the χ² distance lies in [0, 1]:

    χ²(h, g) = ½ Σ_k (h_k − g_k)² / (h_k + g_k)      (terms with h_k + g_k = 0 count 0)
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def lab_histograms(image_rgb: NDArray[np.uint8], labels: NDArray[np.int32], bins: int,
                   count: int | None = None) -> FloatArray:
    """(S, 3·bins) normalised Lab histograms of the superpixels of `labels` ((H, W) ids in [0, S)).

    `image_rgb` is (H, W, 3) uint8 RGB. A superpixel with no pixel gets an all-zero row.
    `count` forces S (default labels.max() + 1).
    """
    if image_rgb.shape[:2] != labels.shape:
        raise ValueError(f"image {image_rgb.shape[:2]} and labels {labels.shape} differ in size")
    if not 1 <= bins <= 256:
        raise ValueError(f"bins must be in 1..256, got {bins}")
    n = int(labels.max()) + 1 if count is None else count
    if labels.size == 0 or n == 0:
        return np.zeros((n, 3 * bins))
    lab = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2LAB).reshape(-1, 3)
    lab_bin = (lab.astype(np.int64) * bins) >> 8  # 0..bins-1
    flat = labels.reshape(-1).astype(np.int64)
    hist = np.empty((n, 3 * bins))
    for c in range(3):
        h = np.bincount(flat * bins + lab_bin[:, c], minlength=n * bins).reshape(n, bins)
        hist[:, c * bins:(c + 1) * bins] = h
    area = np.bincount(flat, minlength=n).astype(np.float64)
    hist /= np.maximum(3.0 * area, 1.0)[:, None]
    return hist


def chi2_pairs(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise χ² distance of two (E, D) descriptor arrays → (E,)."""
    s = a + b
    d = a - b
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(s > 0, d * d / np.where(s > 0, s, 1.0), 0.0)
    return 0.5 * q.sum(axis=-1)


def chi2_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """All-pairs χ² distance of (T, D) and (S, D) descriptors whose rows sum to 1 → (T, S).

    Uses χ² = 1 − 2 Σ_k a_k b_k / (a_k + b_k) for normalised rows, accumulated bin by bin over only the
    rows and columns where both are non-zero: superpixel histograms are sparse (~15 % of the bins of a
    16-bin descriptor are occupied), which makes this ~20× faster than broadcasting (T, S, D).
    (An all-zero row, an empty superpixel, is at ½ the other row's sum, as the definition gives.)
    """
    t, s = a.shape[0], b.shape[0]
    acc = np.zeros((t, s))
    if t == 0 or s == 0:
        return acc
    for k in range(a.shape[1]):
        rows = np.flatnonzero(a[:, k])
        cols = np.flatnonzero(b[:, k])
        if rows.size == 0 or cols.size == 0:
            continue
        ak = a[rows, k][:, None]
        bk = b[cols, k][None, :]
        acc[np.ix_(rows, cols)] += ak * bk / (ak + bk)
    out = np.clip(0.5 * (a.sum(axis=1)[:, None] + b.sum(axis=1)[None, :]) - 2.0 * acc, 0.0, None)
    return out
