"""Condition numbers of the warp operators: the known answer cond₂(N) = λ_max(N)/λ_min(N) of the normal
matrix N = wp·BᵀB + ws·SᴴS + λ·I (worker.warp_math), rebuilt here by hand for one-cell grids."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from worker.warp_math import WarpParams, compute_image_warp

CELL = 10.0
PARAMS = WarpParams(cell_size=CELL)


def one_cell_normal_matrix(origin: tuple[float, float], samples_xy: np.ndarray, p: WarpParams) -> np.ndarray:
    """N (4 × 4, complex) of a 2 × 2-vertex grid (one cell) at `origin` fitted to `samples_xy` (n, 2).

    Written from the energy in the module docstring, not from the code: vertices in the order
    v00, v10, v01, v11 (index j·nx + i), bilinear data rows, triangles (v00, v10, v11), (v00, v11, v01).
    """
    u = (samples_xy[:, 0] - origin[0]) / p.cell_size
    v = (samples_xy[:, 1] - origin[1]) / p.cell_size
    B = np.stack([(1 - u) * (1 - v), u * (1 - v), (1 - u) * v, u * v], axis=1)
    # ṽ3 − ṽ1 − c_T (ṽ2 − ṽ1) with c_T = (v3 − v1)/(v2 − v1) from the rest (unit) triangle:
    # T1 = (v00, v10, v11): c = 1 + i;  T2 = (v00, v11, v01): c = i / (1 + i) = (1 + i)/2
    c1, c2 = 1 + 1j, (1 + 1j) / 2
    S = np.array(
        [
            [c1 - 1, -c1, 0, 1],  # columns v00, v10, v01, v11
            [c2 - 1, 0, 1, -c2],
        ]
    )
    return p.data_weight * B.T @ B + p.shape_weight * S.conj().T @ S + p.regularizer_weight * np.eye(4)


def expected_condition_number(origin: tuple[float, float], samples_xy: np.ndarray, p: WarpParams) -> float:
    return float(np.linalg.cond(one_cell_normal_matrix(origin, samples_xy, p)))


def test_condition_numbers_are_those_of_the_normal_matrices() -> None:
    # three 10 × 10 px superpixels side by side: each gets one 10 px cell, grid origin at its box − ½
    labels = np.repeat((np.arange(30) // 10)[None, :], 10, axis=0).astype(np.int32)
    own = {
        0: np.array([[1.0, 1.0], [8.0, 2.0], [4.0, 7.0]]),
        1: np.array([[11.0, 1.0], [12.0, 2.0], [18.0, 8.0], [15.0, 5.0]]),
    }  # superpixel 2 has no samples: unusable
    xy = np.concatenate([own[0], own[1]])
    warp, stats = compute_image_warp(labels, xy, PARAMS)

    expected = [expected_condition_number((10.0 * s - 0.5, -0.5), own[s], PARAMS) for s in (0, 1)]
    assert min(expected) > 2  # far from 1: max/min and min/max differ
    np.testing.assert_allclose(warp.condition_numbers[:2], expected, rtol=1e-4)
    assert warp.condition_numbers[2] == 0 and stats.n_usable == 2
    assert stats.worst_condition_number == np.float32(max(expected))
    assert np.all(warp.condition_numbers[:2] >= 1)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0, 9), st.floats(0, 9)), min_size=2, max_size=12, unique=True).filter(
        lambda pts: np.std(np.array(pts), axis=0).sum() > 1.5
    ),
    st.floats(0.001, 1.0),
)
def test_condition_number_is_at_least_one_and_matches_numpy(
    pts: list[tuple[float, float]], lam: float
) -> None:
    p = WarpParams(cell_size=CELL, regularizer_weight=lam)
    xy = np.array(pts)
    labels = np.zeros((10, 10), np.int32)
    warp, stats = compute_image_warp(labels, xy, p)
    assert stats.n_usable == 1  # spread > 1 px: not degenerate
    c = float(warp.condition_numbers[0])
    assert c >= 1
    np.testing.assert_allclose(c, expected_condition_number((-0.5, -0.5), xy, p), rtol=1e-4)
    assert stats.worst_condition_number == warp.condition_numbers[0]
