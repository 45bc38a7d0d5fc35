"""Adaptive quality: reduced render size and JPEG quality while the pose moves, full when it rests.

Like nerfstudio's viewer: interaction stays fluid (a smaller image renders and encodes faster) and
the view sharpens as soon as the user stops. "Moving" means the pose to render arrived less than
`rest_delay_s` after the previous one; a pose that then stays alone for `rest_delay_s` is rendered
again at full quality.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FrameQuality:
    """Output size (pixels) and JPEG quality (1–100) of one frame."""

    width: int
    height: int
    jpeg_quality: int
    reduced: bool


@dataclass
class AdaptiveQuality:
    """Chooses the quality of each frame from the viewport and the motion state."""

    width: int
    height: int
    full_quality: int = 85
    moving_quality: int = 60
    moving_scale: float = 0.5
    rest_delay_s: float = 0.15
    enabled: bool = True

    def choose(self, moving: bool) -> FrameQuality:
        """The quality for a frame; `moving` from `is_moving`."""
        if not (self.enabled and moving):
            return FrameQuality(self.width, self.height, self.full_quality, False)
        s = min(1.0, max(0.05, self.moving_scale))
        w = max(16, round(self.width * s))
        h = max(16, round(self.height * s))
        q = min(self.full_quality, self.moving_quality)
        reduced = (w, h) != (self.width, self.height) or q != self.full_quality
        return FrameQuality(min(w, self.width), min(h, self.height), q, reduced)

    def is_moving(self, received_s: float, previous_received_s: float | None) -> bool:
        """True when this pose followed the previous one within the rest delay."""
        return previous_received_s is not None and received_s - previous_received_s < self.rest_delay_s
