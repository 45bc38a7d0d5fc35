"""Camera selection: nearest by position with an orientation penalty; exclusions respected."""

from __future__ import annotations

import numpy as np
import synthetic_scene as ss

from render.camera_selection import CameraSelector, package_scene_depth, selection_penalties


def test_picks_the_nearest_cameras_in_order(scene_package):
    sel = CameraSelector(scene_package)
    cam = ss.novel_camera((0.32, 0.0, 0.0), target=(0.32, 0.0, 6.0))
    # input cameras at x = -0.6, -0.3, 0, 0.3, 0.6 (indices 0..4)
    assert sel.select(cam, k=4) == [3, 4, 2, 1]
    assert sel.select(cam, k=2) == [3, 4]


def test_excluded_cameras_are_never_selected(scene_package):
    sel = CameraSelector(scene_package)
    cam = ss.novel_camera((0.3, 0.0, 0.0), target=(0.3, 0.0, 6.0))
    got = sel.select(cam, exclude=frozenset({3}), k=4)
    assert 3 not in got and len(got) == 4
    assert sel.select(cam, exclude=frozenset(range(5)), k=4) == []
    assert sel.select(cam, k=10) == [3, 2, 4, 1, 0]  # all of them, nearest first (ties by index)


def test_orientation_penalty_prefers_cameras_looking_the_same_way():
    cam = ss.novel_camera((0.0, 0.0, 0.0), target=(0.0, 0.0, 6.0))  # looks along +z
    centers = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.0, 0.8]])
    forwards = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    pen = selection_penalties(centers, forwards, cam, orientation_weight=0.5, scene_depth=5.0)
    # same distance: the one looking the same way wins by weight * depth * 90°
    assert pen[0] < pen[1]
    np.testing.assert_allclose(pen[1] - pen[0], 0.5 * 5.0 * np.pi / 2)
    # farther but aligned beats nearer-but-opposite once the angle weighs in; without it, it does not
    assert pen[0] < pen[2]
    flat = selection_penalties(centers, forwards, cam, orientation_weight=0.0, scene_depth=5.0)
    np.testing.assert_allclose(flat, [0.5, 0.5, 0.8])


def test_scene_depth_is_the_median_superpixel_depth(scene_package):
    d = package_scene_depth(scene_package)
    assert ss.FG_Z <= d <= ss.BG_Z
