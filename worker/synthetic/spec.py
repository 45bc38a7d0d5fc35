"""Scene specification: one switch per effect, plus the capture layout.

World frame of every synthetic scene (metres): +x along the street, +y from the camera path toward
the façade, +z up; the ground is the plane z = 0 and the building fronts stand at
y ≈ `facade_distance` (setbacks up to `max_setback` further back). Capture cameras walk along
y = 0, x = 0, baseline, 2·baseline, … at `camera_height`, looking at the façade (+y).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any


class SpecError(ValueError):
    """A scene spec that cannot be rendered (unknown field, out-of-range value, unknown preset)."""


@dataclass(frozen=True)
class SceneSpec:
    """Everything that defines a synthetic street scene except the seed."""

    # --- capture -------------------------------------------------------------------------------
    n_photos: int = 12
    """Number of capture photos along the street."""
    width: int = 768
    """Image width in pixels."""
    height: int = 512
    """Image height in pixels."""
    focal_factor: float = 0.9
    """Focal length in pixels as a multiple of the width (0.9 → ~58° horizontal field of view)."""
    baseline: float = 1.5
    """Distance between consecutive capture cameras along the street (metres); keep ≤ facade_distance/4."""
    facade_distance: float = 10.0
    """Distance from the camera path to the building fronts (metres)."""
    camera_height: float = 1.6
    """Camera height above the ground (metres)."""
    pitch_deg: float = 0.0
    """Camera pitch, positive looks up (degrees)."""
    rotation_jitter_deg: float = 3.0
    """Random yaw/pitch jitter per photo (uniform ± this, degrees; roll gets a third of it)."""
    position_jitter: float = 0.10
    """Random position jitter per photo (uniform ± this in each axis, metres)."""
    # --- novel (held-out) views ------------------------------------------------------------------
    n_novel_on_path: int = 3
    """Held-out views on the capture path, halfway between capture photos."""
    novel_off_path: tuple[tuple[float, float, float], ...] = (
        (0.0, 2.0, 0.0),
        (0.0, -2.0, 0.0),
        (0.0, 1.0, 1.0),
    )
    """Offsets (dx, dy, dz) in metres of held-out views off the path, placed at spread-out path positions
    (+dy: toward the façade)."""
    # --- content switches ------------------------------------------------------------------------
    windows: bool = True
    """Window grids (frames, mullions, glass) on the façades."""
    blank_patches: bool = True
    """Some façades get a window-less, almost texture-free plaster panel (hard for stereo, on purpose)."""
    building_height: tuple[float, float] = (16.0, 20.0)
    """Range of building heights (metres). Tall enough and no sky is ever visible at pitch 0."""
    max_setback: float = 0.6
    """Buildings stand up to this much behind the façade line (metres): depth steps between buildings."""
    occluders: bool = True
    """Parked cars and thin poles in front of the façades."""
    n_cars: int = 4
    """Number of parked cars when `occluders` is on."""
    n_poles: int = 3
    """Number of thin poles (street lights, signs) when `occluders` is on."""
    vegetation: bool = True
    """Trees with irregular, holey foliage (alpha-tested leaves) on the sidewalk."""
    n_trees: int = 3
    """Number of trees when `vegetation` is on."""
    sky: bool = False
    """Gradient sky with clouds behind the buildings; when off, nothing at all is drawn there."""
    noise: bool = False
    """Gaussian sensor noise on the capture photos (never on novel views, they are references)."""
    noise_sigma: float = 2.0
    """Sensor noise standard deviation in 8-bit levels."""
    exposure: bool = False
    """A different exposure (gain) per capture photo (never on novel views)."""
    exposure_range: float = 0.15
    """Log-gain range: each photo's gain is exp(uniform(−r, r))."""
    # --- rendering -------------------------------------------------------------------------------
    supersample: int = 2
    """Render at this multiple of the output size and area-downsample (anti-aliasing)."""
    texels_per_metre: float = 80.0
    """Façade texture resolution (the ground gets half)."""
    jpeg_quality: int = 95
    """JPEG quality of the written photos."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes carried into scene.json (not used by the renderer)."""

    def validate(self) -> None:
        """Raise SpecError with the offending field unless the spec can be rendered."""
        checks = [
            (self.n_photos >= 2, "n_photos must be ≥ 2"),
            (16 <= self.width <= 8192 and 16 <= self.height <= 8192, "width/height must be in [16, 8192]"),
            (0.2 <= self.focal_factor <= 5.0, "focal_factor must be in [0.2, 5]"),
            (0.0 < self.baseline <= 10.0, "baseline must be in (0, 10] metres"),
            (2.0 <= self.facade_distance <= 100.0, "facade_distance must be in [2, 100] metres"),
            (0.1 <= self.camera_height <= 20.0, "camera_height must be in [0.1, 20] metres"),
            (-60.0 <= self.pitch_deg <= 60.0, "pitch_deg must be in [-60, 60]"),
            (0.0 <= self.rotation_jitter_deg <= 20.0, "rotation_jitter_deg must be in [0, 20]"),
            (0.0 <= self.position_jitter <= 1.0, "position_jitter must be in [0, 1] metres"),
            (self.n_novel_on_path >= 0, "n_novel_on_path must be ≥ 0"),
            (all(len(o) == 3 for o in self.novel_off_path), "novel_off_path entries must be (dx, dy, dz)"),
            (
                all(o[1] < self.facade_distance - 1.0 for o in self.novel_off_path),
                "novel_off_path dy must keep the view at least 1 m in front of the façade",
            ),
            (
                len(self.building_height) == 2 and 2.0 <= self.building_height[0] <= self.building_height[1],
                "building_height must be (low, high) with 2 ≤ low ≤ high",
            ),
            (0.0 <= self.max_setback <= 5.0, "max_setback must be in [0, 5] metres"),
            (self.n_cars >= 0 and self.n_poles >= 0 and self.n_trees >= 0, "object counts must be ≥ 0"),
            (0.0 <= self.noise_sigma <= 50.0, "noise_sigma must be in [0, 50]"),
            (0.0 <= self.exposure_range <= 1.0, "exposure_range must be in [0, 1]"),
            (self.supersample in (1, 2, 3, 4), "supersample must be 1, 2, 3 or 4"),
            (5.0 <= self.texels_per_metre <= 400.0, "texels_per_metre must be in [5, 400]"),
            (1 <= self.jpeg_quality <= 100, "jpeg_quality must be in [1, 100]"),
        ]
        for ok, message in checks:
            if not ok:
                raise SpecError(f"invalid scene spec: {message}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, d: dict[str, Any], base: SceneSpec | None = None) -> SceneSpec:
        """Spec from a dict of field overrides on top of `base` (defaults if None); unknown keys raise."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise SpecError(f"unknown scene spec field(s) {unknown}; known fields: {sorted(names)}")
        values: dict[str, Any] = {}
        for k, v in d.items():
            if k == "novel_off_path":
                v = tuple(tuple(float(c) for c in o) for o in v)
            elif k == "building_height":
                v = tuple(float(c) for c in v)
            values[k] = v
        spec = dataclasses.replace(base or cls(), **values)
        spec.validate()
        return spec
