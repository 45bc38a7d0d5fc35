"""Adaptive quality: reduced while moving, full at rest, never larger than the viewport."""

from __future__ import annotations

from server.sessions.quality import AdaptiveQuality


def test_moving_reduces_size_and_quality_resting_is_full() -> None:
    q = AdaptiveQuality(640, 480, full_quality=90, moving_quality=60, moving_scale=0.5, rest_delay_s=0.15)
    moving = q.choose(moving=True)
    assert (moving.width, moving.height, moving.jpeg_quality, moving.reduced) == (320, 240, 60, True)
    rest = q.choose(moving=False)
    assert (rest.width, rest.height, rest.jpeg_quality, rest.reduced) == (640, 480, 90, False)


def test_motion_is_poses_closer_than_the_rest_delay() -> None:
    q = AdaptiveQuality(100, 100, rest_delay_s=0.15)
    assert q.is_moving(1.10, 1.0) and not q.is_moving(1.2, 1.0) and not q.is_moving(1.0, None)


def test_disabled_or_tiny_viewports_stay_valid() -> None:
    assert not AdaptiveQuality(640, 480, enabled=False).choose(True).reduced
    tiny = AdaptiveQuality(20, 10, moving_scale=0.1).choose(True)
    assert 1 <= tiny.width <= 20 and 1 <= tiny.height <= 10
