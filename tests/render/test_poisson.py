"""Poisson hole filling (numpy multigrid): harmonic fill, known pixels untouched, degenerate sizes."""

from __future__ import annotations

import numpy as np
import pytest

from render.poisson import fill_holes, pyramid_sizes


def ramp(h: int, w: int) -> np.ndarray:
    ys, xs = np.mgrid[0:h, 0:w]
    return np.stack([xs / w, ys / h, 0.5 + 0.0 * xs], -1).astype(np.float32)


def test_a_linear_ramp_is_recovered_inside_a_hole():
    # a linear function is harmonic: the exact membrane over a hole is the ramp itself
    img = ramp(120, 160)
    known = np.ones((120, 160), bool)
    known[40:80, 50:110] = False
    out = fill_holes(img, known, levels=8, iterations=4, coarse_iterations=32)
    err = np.abs(out - img)[~known]
    assert err.max() < 0.03, err.max()
    assert err.mean() < 0.01, err.mean()


def test_more_iterations_converge_further():
    img = ramp(96, 128)
    known = np.ones((96, 128), bool)
    known[20:70, 30:100] = False
    few = np.abs(fill_holes(img, known, iterations=1) - img)[~known].mean()
    many = np.abs(fill_holes(img, known, iterations=20) - img)[~known].mean()
    assert many < few


def test_known_pixels_are_unchanged_and_constant_stays_constant():
    rng = np.random.default_rng(0)
    img = rng.random((50, 70, 3)).astype(np.float32)
    known = rng.random((50, 70)) > 0.3
    out = fill_holes(img, known)
    np.testing.assert_array_equal(out[known], img[known])
    const = np.full((50, 70, 3), 0.25, np.float32)
    np.testing.assert_allclose(fill_holes(const, known), 0.25, atol=1e-6)


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (5, 1), (3, 3), (17, 31)])
def test_degenerate_sizes_and_all_hole_images_stay_finite(shape):
    img = np.ones((*shape, 3), np.float32)
    none_known = np.zeros(shape, bool)
    out = fill_holes(img, none_known)
    assert out.shape == img.shape and np.all(np.isfinite(out))
    np.testing.assert_array_equal(out, 0.0)  # nothing to interpolate from: black, not NaN
    one_known = none_known.copy()
    one_known[0, 0] = True
    out = fill_holes(img * 0.7, one_known, iterations=50, coarse_iterations=200)
    assert np.all(np.isfinite(out)) and out[0, 0, 0] == pytest.approx(0.7)


def test_pyramid_halves_rounding_up_until_small():
    assert pyramid_sizes(800, 600, 20) == [
        (800, 600),
        (400, 300),
        (200, 150),
        (100, 75),
        (50, 38),
        (25, 19),
        (13, 10),
        (7, 5),
        (4, 3),
    ]
    assert pyramid_sizes(800, 600, 3) == [(800, 600), (400, 300), (200, 150)]
    assert pyramid_sizes(3, 2, 8) == [(3, 2)]
