"""The numpy/OpenCV reference backend of the 3-pass renderer (readable; the GL backend must agree).

Registers the modes "ours" and "ours-nosynth" for backend "reference". The camera selection and the
CPU warp (`warp.py`) are shared with the GL backend; the raster (`raster.py`), blend (`blend.py`) and
hole filling (`server.render.poisson`) mirror the GL passes rule for rule.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from server.render import poisson
from server.render.engine import Frame, RendererState, RenderRequest, register_mode
from server.render.reference.blend import blend
from server.render.reference.raster import rasterize
from server.render.reference.warp import ImageGeometry, WarpedImage, build_geometry, warp_image

_GEOMETRY_KEY = "ours.geometry"


def image_geometry(state: RendererState, index: int) -> ImageGeometry:
    """The static warp data of input image `index`, built on first use and cached in `state.cache`."""
    cache: dict[int, ImageGeometry] = state.cache.setdefault(_GEOMETRY_KEY, {})
    if index not in cache:
        cfg = state.config
        cache[index] = build_geometry(
            state.package.images[index], cfg.matte_radius, cfg.matte_depth_tolerance, cfg.max_stretch
        )
    return cache[index]


def warp_selected(
    state: RendererState, request: RenderRequest, drop_synthesized: bool
) -> tuple[list[int], list[WarpedImage], dict[str, float]]:
    """Pass 0 + the CPU part of pass 1: selected cameras (best first) and their warps, with timings."""
    t0 = time.perf_counter()
    cams = state.select_cameras(request.camera, request.exclude)
    t1 = time.perf_counter()
    near = state.config.near_fraction * state.scene_depth
    warped = [
        warp_image(
            image_geometry(state, i), request.camera, near, state.config.max_vertex_coord, drop_synthesized
        )
        for i in cams
    ]
    t2 = time.perf_counter()
    return cams, warped, {"select": (t1 - t0) * 1e3, "warp_cpu": (t2 - t1) * 1e3}


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """[0, 1] float → uint8, rounding halves up (as Mesa writes a float into an RGBA8 target); NaN → 0."""
    x = np.clip(np.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.floor(x * 255.0 + 0.5).astype(np.uint8)


def empty_frame(request: RenderRequest, backend: str, cams: list[int], timings: dict[str, float]) -> Frame:
    """Nothing of any selected image lands in the view (behind, looking away): black, all hole, and no
    hole filling (there is nothing to interpolate from)."""
    cam = request.camera
    stats: dict[str, Any] = {
        "timings_ms": {**timings, "warp": timings.get("warp_cpu", 0.0), "blend": 0.0, "holes": 0.0},
        "hole_fraction": 1.0,
        "holes_ran": False,
        "cameras_used": cams,
        "mode": request.mode,
        "backend": backend,
        "n_triangles": 0,
    }
    return Frame(rgb=np.zeros((cam.height, cam.width, 3), np.uint8), stats=stats)


def render_ours(state: RendererState, request: RenderRequest, drop_synthesized: bool = False) -> Frame:
    """The 3-pass local-warp renderer, numpy path."""
    cam = request.camera
    cfg = state.config
    cams, warped, timings = warp_selected(state, request, drop_synthesized)
    if not any(w.n_triangles for w in warped):
        return empty_frame(request, "reference", cams, timings)
    t0 = time.perf_counter()
    layers = [
        rasterize(
            image_geometry(state, i),
            w,
            state.package.images[i].photo,
            np.asarray(state.package.images[i].labels, np.int32),
            cam.width,
            cam.height,
            cfg.matte_depth_push,
        )
        for i, w in zip(cams, warped, strict=True)
    ]
    t1 = time.perf_counter()
    centers = [state.package.images[i].camera.center for i in cams]
    rgb, known = blend(layers, centers, cam, cfg)
    t2 = time.perf_counter()
    hole_fraction = float(1.0 - known.mean()) if known.size else 0.0
    holes_ran = hole_fraction > 0
    if holes_ran:
        # as on the GPU, the holes are filled from the blended image at 8 bits
        rgb = to_uint8(rgb).astype(np.float32) / np.float32(255.0)
        rgb = poisson.fill_holes(
            rgb, known, cfg.poisson_levels, cfg.poisson_iterations, cfg.poisson_coarse_iterations
        )
    t3 = time.perf_counter()
    timings.update(raster=(t1 - t0) * 1e3, blend=(t2 - t1) * 1e3, holes=(t3 - t2) * 1e3)
    timings["warp"] = timings["warp_cpu"] + timings["raster"]
    stats: dict[str, Any] = {
        "timings_ms": timings,
        "hole_fraction": hole_fraction,
        "holes_ran": holes_ran,
        "cameras_used": cams,
        "mode": request.mode,
        "backend": "reference",
        "n_triangles": int(sum(w.n_triangles for w in warped)),
        # (evaluation helper's edit) per-pixel mask of what the inputs covered before hole filling, for
        # server.evaluation's "covered pixels" metrics; an array, so sessions drop it from wire stats
        "covered": known,
    }
    return Frame(rgb=to_uint8(rgb), stats=stats)


def _ours(state: RendererState, request: RenderRequest) -> Frame:
    return render_ours(state, request, drop_synthesized=False)


def _ours_nosynth(state: RendererState, request: RenderRequest) -> Frame:
    return render_ours(state, request, drop_synthesized=True)


register_mode("ours", "reference", _ours)
register_mode("ours-nosynth", "reference", _ours_nosynth)
