"""PSNR / SSIM / coverage metrics."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio

from evaluation.metrics import PSNR_CAP_DB, mean_scores, psnr, score_image, ssim


def _images(seed: int = 0):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    b = np.clip(a.astype(int) + rng.integers(-20, 21, a.shape), 0, 255).astype(np.uint8)
    return a, b


def test_psnr_matches_scikit_image():
    a, b = _images()
    assert psnr(b, a) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=255), abs=1e-9)


def test_identical_images_are_capped_not_infinite():
    a, _ = _images()
    assert psnr(a, a) == PSNR_CAP_DB
    assert ssim(a, a) == pytest.approx(1.0)


def test_covered_metrics_ignore_the_holes():
    a, b = _images()
    rendered = a.copy()
    rendered[:, 25:] = 0  # right half is a hole
    covered = np.zeros(a.shape[:2], bool)
    covered[:, :25] = True
    s = score_image(rendered, a, covered)
    assert s.coverage == pytest.approx(0.5)
    assert s.psnr_covered == PSNR_CAP_DB
    assert s.psnr < 15
    assert s.ssim_covered > s.ssim


def test_empty_mask_gives_nan_and_means_skip_it():
    a, b = _images()
    s = score_image(b, a, np.zeros(a.shape[:2], bool))
    assert np.isnan(s.psnr_covered) and s.coverage == 0.0
    m = mean_scores([s.as_dict(), score_image(b, a, np.ones(a.shape[:2], bool)).as_dict()], ("psnr_covered",))
    assert np.isfinite(m["psnr_covered"])


def test_size_mismatch_is_a_clear_error():
    a, _ = _images()
    with pytest.raises(ValueError, match="differ in size"):
        psnr(a[:10], a)


def test_nan_in_a_float_render_is_scored_as_black():
    a, _ = _images()
    f = a.astype(np.float64) / 255
    f[0, 0] = np.nan
    assert np.isfinite(psnr(f, a)) and np.isfinite(ssim(f, a))
