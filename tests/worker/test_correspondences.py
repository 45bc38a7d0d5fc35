"""Superpixel correspondence graph: superpixels of different images that see the same SfM point."""

from __future__ import annotations

import numpy as np
from superpixel_scenes import block_superpixels

from proto.cameras import Camera
from worker.artifacts import Calibration, Superpixels
from worker.stages.correspondences import correspondence_edges, observation_table


def _camera() -> Camera:
    K = np.array([[50.0, 0, 20], [0, 50.0, 20], [0, 0, 1]])
    return Camera(K=K, R=np.eye(3), t=np.zeros(3), width=40, height=40)


Obs = list[tuple[list[int], list[tuple[float, float]]]]


def _calibration(obs: Obs, registered: list[bool]) -> Calibration:
    return Calibration(
        cameras=[_camera() if r else None for r in registered],
        points=np.zeros((10, 3)), colors=np.zeros((10, 3), np.uint8),
        observations=[(np.asarray(p, np.int64), np.asarray(xy, np.float64).reshape(-1, 2)) for p, xy in obs],
    )


def test_shared_points_link_superpixels_across_images():
    sps = Superpixels([block_superpixels(40, 40, 20)] * 3)  # 4 superpixels: 0 1 / 2 3
    calib = _calibration([
        ([0, 1, 2], [(5, 5), (30, 5), (5, 30)]),     # image 0: point 0 in sp 0, 1 in sp 1, 2 in sp 2
        ([0, 1], [(25, 25), (25.4, 24.6)]),          # image 1: points 0, 1 both in sp 3
        ([0, 2, 7], [(2, 2), (39.4, 39.4), (50, 5)]),  # image 2: point 7 falls outside the image
    ], [True, True, True])
    edges = correspondence_edges(observation_table(calib, sps))
    expected = {(0, 0, 1, 3), (0, 1, 1, 3), (0, 0, 2, 0), (1, 3, 2, 0), (0, 2, 2, 3)}
    assert {tuple(e) for e in edges.tolist()} == expected
    assert edges.dtype == np.int32 and edges.shape == (5, 4)
    assert np.all(edges[:, 0] < edges[:, 2])


def test_min_shared_points_and_unregistered_images():
    sps = Superpixels([block_superpixels(40, 40, 20)] * 3)
    calib = _calibration([
        ([0, 1], [(5, 5), (6, 6)]),
        ([0, 1], [(30, 30), (31, 31)]),
        ([0, 1], [(5, 5), (6, 6)]),  # unregistered: ignored
    ], [True, True, False])
    table = observation_table(calib, sps)
    assert set(table[:, 1].tolist()) == {0, 1}
    assert correspondence_edges(table, 2).tolist() == [[0, 0, 1, 3]]
    assert correspondence_edges(table, 3).shape == (0, 4)


def test_no_observations_gives_no_edges():
    sps = Superpixels([block_superpixels(40, 40, 20)] * 2)
    calib = _calibration([([], []), ([], [])], [True, True])
    assert correspondence_edges(observation_table(calib, sps)).shape == (0, 4)


def test_many_images_vectorised_matches_pairwise_definition():
    rng = np.random.default_rng(0)
    n_img, n_pts = 12, 300
    sps = Superpixels([block_superpixels(40, 40, 10)] * n_img)
    obs = []
    seen = rng.random((n_img, n_pts)) < 0.4
    pos = rng.uniform(0, 39, (n_img, n_pts, 2))
    for i in range(n_img):
        p = np.flatnonzero(seen[i])
        obs.append((p.tolist(), [tuple(v) for v in pos[i, p]]))
    calib = _calibration(obs, [True] * n_img)
    got = {tuple(e) for e in correspondence_edges(observation_table(calib, sps)).tolist()}
    lab = sps.images[0].labels
    want = set()
    for a in range(n_img):
        for b in range(a + 1, n_img):
            for p in np.flatnonzero(seen[a] & seen[b]):
                xa, ya = np.rint(pos[a, p]).astype(int)
                xb, yb = np.rint(pos[b, p]).astype(int)
                want.add((a, int(lab[ya, xa]), b, int(lab[yb, xb])))
    assert got == want
