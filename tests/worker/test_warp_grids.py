"""The building blocks of the warp operators, by known answers: the grid over each superpixel, the
similarity rows of its triangles, interpolation weights inside a cell, and which superpixel a sample
falls in (proto.package.ImageWarp documents the layout)."""

from __future__ import annotations

import numpy as np
import pytest

from worker.warp_math import (
    assign_samples,
    interpolation_weights,
    median_sample_depth,
    reject_depth_outliers,
    rest_vertices,
    similarity_rows,
    superpixel_grids,
)


def test_a_grid_is_centred_on_its_superpixel_and_covers_it() -> None:
    labels = np.full((6, 12), 1, np.int32)
    labels[1:4, 2:12] = 0  # superpixel 0: pixels x 2…11 (10 wide), y 1…3 (3 high)
    origin, shape = superpixel_grids(labels, 2, cell_size=4.0)
    assert origin.dtype == np.float64 and shape.dtype == np.int32
    # x: 10 px need 3 cells (12 px): 1 px of margin each side of [1.5, 11.5]; y: 3 px, 1 cell of 4
    assert shape[0].tolist() == [4, 2] and origin[0].tolist() == [0.5, 0.0]
    assert shape[1].tolist() == [4, 3] and origin[1].tolist() == [-0.5, -1.5]  # the whole 12×6 image


def test_absent_labels_get_no_grid_and_the_others_still_do() -> None:
    labels = np.zeros((4, 8), np.int32)
    labels[:, 4:] = 2  # superpixel 1 does not occur
    origin, shape = superpixel_grids(labels, 4, cell_size=2.0)
    assert shape.tolist() == [[3, 3], [0, 0], [3, 3], [0, 0]]
    assert origin[2].tolist() == [3.5, -0.5] and origin[1].tolist() == [0.0, 0.0]


def test_labels_at_the_top_of_a_small_integer_type_get_their_grid() -> None:
    labels = np.zeros((2, 4), np.uint8)
    labels[:, 2:] = 255  # label + 1 must not wrap around in uint8
    _, shape = superpixel_grids(labels, 256, cell_size=2.0)
    assert shape[255].tolist() == [2, 2] and shape[0].tolist() == [2, 2]


def test_labels_past_the_superpixel_count_are_ignored() -> None:
    labels = np.array([[0, 0, 5, 5]], np.int32)
    origin, shape = superpixel_grids(labels, 2, cell_size=2.0)
    assert shape.shape == (2, 2) and shape[0].tolist() == [2, 2] and shape[1].tolist() == [0, 0]


def test_the_similarity_rows_of_one_cell() -> None:
    rows = similarity_rows(2, 2)  # vertices v00=0, v10=1, v01=2, v11=3
    # T0 = (v00, v10, v11): c = (v11 − v00)/(v10 − v00) = 1 + i at rest
    assert np.allclose(rows[0], [1j, -(1 + 1j), 0, 1])
    # T1 = (v00, v11, v01): c = (v01 − v00)/(v11 − v00) = i/(1 + i) = (1 + i)/2
    assert np.allclose(rows[1], [-0.5 + 0.5j, 0, 1, -(0.5 + 0.5j)])


@pytest.mark.parametrize(("nx", "ny"), [(3, 2), (2, 4), (4, 3)])
def test_similarity_rows_vanish_exactly_on_similarities_of_the_rest_grid(nx: int, ny: int) -> None:
    rows = similarity_rows(nx, ny)
    assert rows.shape == (2 * (nx - 1) * (ny - 1), nx * ny)
    assert all(np.count_nonzero(r) == 3 for r in rows)  # each row: one triangle's three vertices
    v = rest_vertices(np.array([[3.0, -2.0]]), nx, ny, 5.0)[0]
    for a, b in ((1.0, 0.0), (0.7 - 1.9j, 4.0 + 2.0j)):
        assert np.abs(rows @ (a * v + b)).max() < 1e-9
    sheared = v.real + 1j * (v.imag + 0.3 * v.real)  # not a similarity: every cell's triangles see it
    residual = np.abs(rows @ sheared).reshape(-1, 2)
    assert np.all(residual > 1e-3)


def test_bilinear_weights_of_a_point_inside_a_cell() -> None:
    idx, w = interpolation_weights(np.array([[1.25, 0.75]]), 3, 3, "bilinear")  # cell (1, 0) of a 3×3 grid
    assert idx[0].tolist() == [1, 2, 5, 4]  # v00, v10, v11, v01
    assert np.allclose(w[0], [0.75 * 0.25, 0.25 * 0.25, 0.25 * 0.75, 0.75 * 0.75])


def test_barycentric_weights_use_the_triangle_the_point_is_in() -> None:
    idx, w = interpolation_weights(np.array([[0.75, 1.25], [0.25, 1.75]]), 2, 3, "barycentric")
    assert idx.tolist() == [[2, 3, 5, 4], [2, 3, 5, 4]]  # cell (0, 1)
    assert np.allclose(w[0], [0.25, 0.5, 0.25, 0.0])  # u = 0.75 ≥ v = 0.25: (v00, v10, v11)
    assert np.allclose(w[1], [0.25, 0.0, 0.25, 0.5])  # u = 0.25 < v = 0.75: (v00, v11, v01)


def test_points_past_the_border_use_the_border_cell() -> None:
    idx, w = interpolation_weights(np.array([[-0.5, 2.5], [0.25, 0.5]]), 3, 3, "bilinear")
    assert idx[0].tolist() == [3, 4, 7, 6]  # clipped to cell (0, 1); the weights extrapolate
    assert np.allclose(w[0], [-0.75, 0.25, -0.75, 2.25]) and np.isclose(w[0].sum(), 1.0)
    assert idx[1].tolist() == [0, 1, 4, 3]  # a point in the first cell stays in it


def test_samples_fall_in_the_superpixel_of_their_nearest_pixel() -> None:
    labels = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    xy = np.array([[0.4, 0.4], [1.6, 0.2], [2.2, 1.3], [-0.6, 0.0], [2.7, 0.0], [0.0, 1.6],
                   [np.nan, 1.0], [1.0, np.inf], [1.0, 1.0]])  # fmt: skip
    sp = assign_samples(labels, xy)
    assert sp.dtype == np.int64
    assert sp.tolist() == [0, 2, 5, -1, -1, -1, -1, -1, 4]  # off the image or not finite: −1


def test_the_median_depth_of_a_superpixel_ignores_unassigned_and_non_finite_samples() -> None:
    sample_sp = np.array([0, 0, 0, 1, 1, -1, -1, 1])
    depth = np.array([1.0, 2.0, 9.0, 4.0, 6.0, 100.0, 100.0, np.nan])
    assert median_sample_depth(sample_sp, depth, 3)[:2].tolist() == [2.0, 5.0]
    assert np.isnan(median_sample_depth(sample_sp, depth, 3)[2])


def test_a_sample_exactly_at_the_depth_tolerance_is_kept() -> None:
    sample_sp = np.array([0, 0, 0, 0, 0])
    depth = np.array([2.0, 2.0, 2.0, 2.5, 2.6])  # median 2; 2.5 is 25 % off, 2.6 is 30 % off
    assert reject_depth_outliers(sample_sp, depth, 1, 0.25).tolist() == [0, 0, 0, 0, -1]
