"""Named scene presets. The names are a contract other areas' tests use: change contents, not names."""

from __future__ import annotations

import json
from pathlib import Path

from worker.synthetic.spec import SceneSpec, SpecError

PRESETS: dict[str, SceneSpec] = {
    # 12 photos, façades with windows, ground, trees, cars, poles; no sky (tall buildings, level camera).
    "street": SceneSpec(noise=True, noise_sigma=1.5, exposure=True, exposure_range=0.12),
    # the same street with low buildings and cameras pitched up: sky visible at the top.
    "street-sky": SceneSpec(
        sky=True,
        building_height=(6.5, 9.0),
        pitch_deg=12.0,
        noise=True,
        noise_sigma=1.5,
        exposure=True,
        exposure_range=0.12,
    ),
    # façade + ground only: no occluders, vegetation, sky, noise or exposure change (fast tests).
    "street-plain": SceneSpec(occluders=False, vegetation=False, sky=False),
    # 6 small photos of façades, ground and one car: fast service/browser tests, still SfM-able
    # (no blank patches: at 384 px a 4 m blank panel can leave too few features to register).
    "tiny": SceneSpec(
        n_photos=6,
        width=384,
        height=256,
        baseline=1.2,
        occluders=True,
        n_cars=1,
        n_poles=0,
        vegetation=False,
        sky=False,
        n_novel_on_path=2,
        novel_off_path=((0.0, 2.0, 0.0),),
        blank_patches=False,
        texels_per_metre=64.0,
    ),
}


def load_preset(name: str) -> SceneSpec:
    """The preset called `name`; SpecError listing the presets if there is none."""
    try:
        return PRESETS[name]
    except KeyError:
        raise SpecError(f"unknown preset {name!r}; presets: {', '.join(sorted(PRESETS))}") from None


def load_spec(spec_or_preset: str | Path) -> tuple[SceneSpec, str | None]:
    """A preset name or a JSON spec file → (spec, preset name or None).

    A JSON file holds field overrides; an optional "preset" key names the base (default: defaults).
    """
    text = str(spec_or_preset)
    if text in PRESETS:
        return load_preset(text), text
    path = Path(text)
    if not path.is_file():
        raise SpecError(f"{text!r} is neither a preset ({', '.join(sorted(PRESETS))}) nor a JSON spec file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise SpecError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(doc, dict):
        raise SpecError(f"{path}: a spec file must hold a JSON object of spec fields")
    base_name = doc.pop("preset", None)
    base = load_preset(base_name) if base_name is not None else None
    return SceneSpec.from_dict(doc, base=base), base_name
