"""depth_samples: visibility test for SfM points, MVS subsampling, sources and point ids."""

from __future__ import annotations

import numpy as np

from proto.cameras import Camera
from worker.artifacts import SOURCE_MVS, SOURCE_SFM, Calibration, DenseDepth, Ingested
from worker.stages import depth_samples

W, H = 100, 80


def scene() -> tuple[Ingested, Calibration, DenseDepth, Camera]:
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    cam = Camera(K=K, R=np.eye(3), t=np.zeros(3), width=W, height=H)
    depth = np.zeros((H, W), np.float32)
    depth[:, :50] = 5.0  # a wall at z = 5 over the left half; nothing reconstructed on the right
    pix = np.array([[10.0, 10.0], [20.0, 30.0], [30.0, 40.0], [80.0, 40.0], [15.0, 15.0]])
    z = np.array([5.0, 5.02, 8.0, 5.0, 4.0])
    points = cam.backproject(pix, z)
    points = np.vstack([points, [[0.0, 0.0, -3.0]]])  # behind the camera
    observed = np.array([0, 4])  # the feature tracks of this image: points 0 and 4
    calib = Calibration(cameras=[cam, None], points=points, colors=np.zeros((6, 3), np.uint8),
                        observations=[(observed, pix[observed]), (np.zeros(0, np.int64), np.zeros((0, 2)))])
    img = np.zeros((H, W, 3), np.uint8)
    ing = Ingested(names=["a.png", "b.png"], images=[img, img], original_paths=["a", "b"],
                   original_sizes=[(W, H)] * 2)
    return ing, calib, DenseDepth(depth=[depth, None]), cam


def test_visibility_keeps_observed_and_consistent_points_only() -> None:
    ing, calib, dense, cam = scene()
    s = depth_samples.image_samples(depth_samples.Config(), 0, ing, calib, dense)
    sfm = s.source == SOURCE_SFM
    # 0 observed; 1 unobserved but on the MVS surface (2 % tol: 5.02 vs 5); 2 hidden behind the wall;
    # 3 where MVS has nothing; 4 observed (kept even off the MVS surface); 5 behind the camera
    assert sorted(s.point_id[sfm].tolist()) == [0, 1, 4]
    X = cam.backproject(s.xy[sfm].astype(np.float64), s.depth[sfm].astype(np.float64))
    assert np.allclose(X, calib.points[s.point_id[sfm]], atol=1e-4)


def test_mvs_is_subsampled_to_one_sample_per_block() -> None:
    ing, calib, dense, _ = scene()
    for stride, expected in ((1, 50 * 80), (2, 25 * 40), (3, 17 * 27)):
        s = depth_samples.image_samples(depth_samples.Config(mvs_stride=stride), 0, ing, calib, dense)
        mvs = s.source == SOURCE_MVS
        assert mvs.sum() == expected
        assert (s.point_id[mvs] == -1).all() and np.allclose(s.depth[mvs], 5.0)
        assert (s.xy[mvs, 0] < 50).all()  # only where there is depth
        blocks = {(int(x) // stride, int(y) // stride) for x, y in s.xy[mvs]}
        assert len(blocks) == expected


def test_subsample_prefers_the_block_centre() -> None:
    d = np.zeros((3, 6), np.float32)
    d[:, :3] = 1.0
    d[0, 3] = 2.0  # only a corner pixel valid in the second block
    ys, xs = depth_samples.subsample_depth(d, 3)
    assert sorted(zip(ys.tolist(), xs.tolist(), strict=True)) == [(0, 3), (1, 1)]


def test_unregistered_image_gets_empty_samples() -> None:
    ing, calib, dense, _ = scene()
    s = depth_samples.image_samples(depth_samples.Config(), 1, ing, calib, dense)
    assert s.xy.shape == (0, 2) and len(s.depth) == len(s.source) == len(s.point_id) == 0


def test_no_points_and_no_depth_is_finite_and_empty() -> None:
    ing, calib, dense, _ = scene()
    calib.points = np.zeros((0, 3))
    calib.observations = [(np.zeros(0, np.int64), np.zeros((0, 2)))] * 2
    dense.depth[0] = np.zeros((H, W), np.float32)
    s = depth_samples.image_samples(depth_samples.Config(), 0, ing, calib, dense)
    assert len(s.depth) == 0 and s.xy.shape == (0, 2)
