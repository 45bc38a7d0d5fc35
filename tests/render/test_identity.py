"""Identity and stretch-guard behaviour of the "ours" renderer (reference and GL backends).

Identity: rendered at an input camera with nothing excluded, every superpixel of that photo warps onto
itself (its operator reproduces the rest grid for q = z) and gets by far the largest blend weight
(angular penalty 0), so the render must reproduce the photo — any pixel-centre, texture-coordinate,
y-flip, bilinear-offset or matte-alignment convention bug shows up here as a PSNR drop.

Stretch guard: a superpixel whose samples include an outlier depth is warped into a huge sheared grid
in any other view; the renderer must drop it instead of painting it over the scene.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import synthetic_scene

from proto.package import Package
from render.engine import RenderConfig, RenderRequest, create_renderer
from render.warp_geometry import build_geometry, warp_image


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR (dB, peak 255) of uint8 images over `mask` (all pixels when None)."""
    d = a.astype(np.float64) - b.astype(np.float64)
    if mask is not None:
        d = d[mask]
    mse = float(np.mean(d**2))
    return 99.0 if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def scene_pixels(package: Package, i: int) -> np.ndarray:
    """Pixels of photo i that see the scene (the synthetic scene's background is black, no samples)."""
    photo = package.images[i].photo
    return np.asarray(photo.max(axis=2) > 0)


@pytest.mark.parametrize("i", [0, 2, 4])
def test_reference_identity_reproduces_the_photo(scene_package: Package, reference_renderer, i: int) -> None:  # noqa: ANN001
    image = scene_package.images[i]
    frame = reference_renderer.render(RenderRequest(camera=image.camera, mode="ours"))
    assert frame.stats["cameras_used"][0] == i
    assert psnr(frame.rgb, image.photo, scene_pixels(scene_package, i)) > 40.0


@pytest.mark.parametrize("i", [0, 2, 4])
def test_gl_identity_reproduces_the_photo(scene_package: Package, gl_renderer, i: int) -> None:  # noqa: ANN001
    image = scene_package.images[i]
    frame = gl_renderer.render(RenderRequest(camera=image.camera, mode="ours"))
    assert "error" not in frame.stats
    assert psnr(frame.rgb, image.photo, scene_pixels(scene_package, i)) > 40.0


def corrupted_package(package: Package, image: int) -> tuple[Package, int]:
    """A copy of `package` where one panel superpixel of `image` has one sample at a fifth of its depth (an
    MVS outlier); returns the package and the superpixel."""
    pk = copy.copy(package)
    pk.images = list(package.images)
    im = copy.copy(package.images[image])
    sidx = np.asarray(im.sample_index)
    off = np.asarray(im.sample_offset)
    n = np.diff(off)
    depth = np.asarray(im.sp_median_depth)
    # a superpixel on the panel (z = 4) with many samples, not at the image border
    cand = np.flatnonzero((n >= 6) & (np.abs(depth - 4.0) < 0.2))
    s = int(cand[len(cand) // 2])
    sd = np.array(im.sample_depth, np.float32, copy=True)
    sd[sidx[off[s]]] *= 0.2
    im.sample_depth = sd
    pk.images[image] = im
    return pk, s


def test_stretch_guard_drops_a_superpixel_with_an_outlier_sample(scene_package: Package) -> None:
    pk, s = corrupted_package(scene_package, 2)
    novel = synthetic_scene.novel_camera((0.45, 0.1, 0.0))
    guarded = warp_image(build_geometry(pk.images[2], max_stretch=2.0), novel, 0.06, 1e5)
    unguarded = warp_image(build_geometry(pk.images[2]), novel, 0.06, 1e5)
    assert unguarded.keep[s] and not guarded.keep[s]
    # no clean superpixel is dropped by the guard in a view this close
    clean = warp_image(build_geometry(scene_package.images[2], max_stretch=2.0), novel, 0.06, 1e5)
    clean_unguarded = warp_image(build_geometry(scene_package.images[2]), novel, 0.06, 1e5)
    assert np.array_equal(clean.keep, clean_unguarded.keep)


def test_stretch_guard_keeps_the_outlier_off_the_render(scene_package: Package) -> None:
    pk, _ = corrupted_package(scene_package, 2)
    novel = synthetic_scene.novel_camera((0.15, 0.05, 0.0))
    truth = np.round(synthetic_scene.trace(novel)[0] * 255).astype(np.uint8)
    scores = {}
    for stretch in (2.0, np.inf):
        r = create_renderer(pk, backend="reference", config=RenderConfig(max_stretch=stretch))
        scores[stretch] = psnr(r.render(RenderRequest(camera=novel, mode="ours")).rgb, truth)
    assert scores[2.0] > scores[np.inf] + 1.0
