"""Named scene presets. The names are a contract other areas' tests use: change contents, not names."""

from __future__ import annotations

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
