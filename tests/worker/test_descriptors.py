"""Lab histogram descriptors and χ² distances of superpixels."""

from __future__ import annotations

import numpy as np
import pytest

from worker.descriptors import chi2_matrix, chi2_pairs, lab_histograms


def _two_region_image() -> tuple[np.ndarray, np.ndarray]:
    img = np.zeros((20, 40, 3), np.uint8)
    img[:, :20] = (200, 30, 30)
    img[:, 20:] = (30, 160, 40)
    labels = np.zeros((20, 40), np.int32)
    labels[:, 10:20] = 1
    labels[:, 20:30] = 2
    labels[:, 30:] = 3
    return img, labels


def test_histograms_are_normalised_per_channel_and_concatenated():
    img, labels = _two_region_image()
    h = lab_histograms(img, labels, bins=8)
    assert h.shape == (4, 24)
    np.testing.assert_allclose(h.sum(axis=1), 1.0)
    np.testing.assert_allclose(h[:, :8].sum(axis=1), 1 / 3)


def test_chi2_zero_for_same_colour_and_one_for_disjoint_colours():
    img, labels = _two_region_image()
    h = lab_histograms(img, labels, bins=8)
    d = chi2_matrix(h, h)
    assert d[0, 1] == pytest.approx(0.0)
    assert d[2, 3] == pytest.approx(0.0)
    assert 0.3 < d[0, 2] <= 1.0  # red vs green differ in every channel except perhaps one bin of L
    np.testing.assert_allclose(d, d.T)
    np.testing.assert_allclose(chi2_pairs(h[[0, 0]], h[[1, 2]]), d[0, [1, 2]])


def test_chi2_matrix_matches_the_definition_on_sparse_histograms():
    rng = np.random.default_rng(1)
    a = rng.random((37, 12)) * (rng.random((37, 12)) < 0.3)
    b = rng.random((23, 12)) * (rng.random((23, 12)) < 0.3)
    a[0] = 0  # an empty superpixel
    a[1:] /= np.maximum(a[1:].sum(axis=1, keepdims=True), 1e-12)
    b /= np.maximum(b.sum(axis=1, keepdims=True), 1e-12)
    b[b.sum(axis=1) == 0, 0] = 1.0
    want = chi2_pairs(a[:, None, :], b[None, :, :])
    np.testing.assert_allclose(chi2_matrix(a, b), want, atol=1e-12)


def test_empty_superpixel_and_zero_bins_are_finite():
    img, labels = _two_region_image()
    h = lab_histograms(img, labels, bins=4, count=6)  # ids 4, 5 have no pixel
    assert np.all(h[4:] == 0)
    d = chi2_matrix(h, h)
    assert np.all(np.isfinite(d))
    assert d[4, 5] == 0.0


def test_bad_bins_rejected():
    img, labels = _two_region_image()
    with pytest.raises(ValueError, match="bins"):
        lab_histograms(img, labels, bins=0)
