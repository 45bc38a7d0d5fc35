"""Baseline `ulr`: unstructured lumigraph rendering (Buehler et al., SIGGRAPH 2001) on a proxy mesh.

The proxy is the package's Poisson surface of the point cloud (extras "proxy_vertices" (V, 3) float32
and "proxy_faces" (F, 3) int32, from the worker's `proxy_mesh` stage). Per novel pixel:

1. the proxy's depth in the novel view gives the surface point p (pixels the proxy misses are holes);
2. every input camera i not excluded gets a penalty
       penalty_i = angle(p − c_i, p − c) + resolution_weight · max(0, ‖p − c_i‖ − ‖p − c‖) / ‖p − c‖
   (angle in radians; the resolution term penalises cameras farther from p than the novel one),
   and +∞ when p projects outside photo i or is hidden in it: its camera z exceeds (1 + tol) × the
   proxy's own depth map of camera i at that pixel (a shadow-map visibility test);
3. the k best cameras are blended with Buehler's k-nearest normalised weights
       w̃_i = 1 − penalty_i / penalty_(k+1),   w_i = w̃_i / Σ_j w̃_j
   (penalty_(k+1) the (k+1)-th smallest penalty; with fewer candidates, the largest finite one × 1.01
   plus a small constant, so the last camera still gets a small weight).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from render.baselines.common import F64, camera_for_size, pixel_grid, sample_photo, to_frame
from render.baselines.raster import rasterize_mesh
from render.types import Frame, RendererState, RenderRequest

log = logging.getLogger(__name__)

MODE = "ulr"


class ProxyMissingError(RuntimeError):
    """The package has no proxy mesh (ULR cannot render)."""


@dataclass(frozen=True)
class ULRConfig:
    """Parameters of the `ulr` baseline."""

    k: int = 4
    """Cameras blended per pixel (Buehler's k)."""
    resolution_weight: float = 0.2
    """Weight of the relative resolution penalty against the angle penalty (radians)."""
    visibility_tolerance: float = 0.02
    """Relative depth slack of the shadow-map visibility test."""
    shadow_map_max_side: int = 512
    """Input-camera proxy depth maps are rasterised at most this many pixels on the long side."""


def proxy_mesh(state: RendererState) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """The package's proxy mesh (vertices (V, 3), faces (F, 3)); ProxyMissingError when absent."""
    ex = state.package.extras
    if "proxy_vertices" not in ex or "proxy_faces" not in ex or len(ex["proxy_faces"]) == 0:
        raise ProxyMissingError(
            "the package has no proxy mesh (extras proxy_vertices/proxy_faces): rebuild it "
            "with the proxy_mesh stage to render mode 'ulr'"
        )
    V = np.asarray(ex["proxy_vertices"], np.float64).reshape(-1, 3)
    F = np.asarray(ex["proxy_faces"], np.int64).reshape(-1, 3)
    ok = (F >= 0).all(1) & (F < len(V)).all(1)
    return V, F[ok].astype(np.int32)


def _shadow_maps(state: RendererState, config: ULRConfig) -> list[tuple[Camera, NDArray[np.float32]]]:
    """Per input camera: (the camera at shadow-map size, the proxy's depth map, +inf where empty)."""
    cache = state.cache.setdefault(MODE, {})
    if "shadow" not in cache:
        V, F = proxy_mesh(state)
        maps = []
        for im in state.package.images:
            c = camera_for_size(im.camera, config.shadow_map_max_side)
            depth = rasterize_mesh(c, V, F).depth
            # max over 3×3: a point seen at a grazing angle is not declared hidden by its own surface
            maps.append((c, cv2.dilate(depth, np.ones((3, 3), np.uint8))))
        cache["shadow"] = maps
    shadow: list[tuple[Camera, NDArray[np.float32]]] = cache["shadow"]
    return shadow


def ulr_penalties(points: F64, novel_center: F64, input_center: F64, resolution_weight: float) -> F64:
    """(P,) ULR angle + resolution penalty of one input camera for surface points (P, 3)."""
    a = points - input_center[None, :]
    b = points - novel_center[None, :]
    na = np.linalg.norm(a, axis=1)
    nb = np.linalg.norm(b, axis=1)
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-30)
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    res = np.maximum(na - nb, 0.0) / np.maximum(nb, 1e-12)
    return ang + resolution_weight * res


def ulr_weights(penalty: F64, k: int) -> F64:
    """Buehler's k-nearest normalised weights (N, P) from penalties (N, P) (+inf = unusable)."""
    n, p = penalty.shape
    w = np.zeros((n, p))
    if n == 0:
        return w
    kk = min(k, n)
    finite = np.isfinite(penalty)
    order = np.argsort(np.where(finite, penalty, np.inf), axis=0)
    cols = np.arange(p)
    if n > kk:
        thresh = penalty[order[kk], cols]
    else:
        thresh = np.full(p, np.inf)
    # fewer than k+1 usable cameras: threshold just above the worst usable one
    worst = np.max(np.where(finite, penalty, -np.inf), axis=0)
    fallback = worst * 1.01 + 1e-3
    thresh = np.where(np.isfinite(thresh), thresh, fallback)
    for r in range(kk):
        idx = order[r]
        pen = penalty[idx, cols]
        ok = np.isfinite(pen) & np.isfinite(thresh)
        w[idx, cols] = np.where(ok, np.maximum(1.0 - pen / np.where(ok, thresh, 1.0), 0.0), 0.0)
    total = w.sum(0)
    # all k penalties equal to the threshold: weight them evenly
    tie = (total <= 1e-12) & finite.any(0)
    if tie.any():
        for r in range(kk):
            idx = order[r]
            good = tie & np.isfinite(penalty[idx, cols])
            w[idx[good], cols[good]] = 1.0
        total = w.sum(0)
    return np.where(total > 0, w / np.maximum(total, 1e-12), 0.0)


def render_ulr(state: RendererState, request: RenderRequest, config: ULRConfig = ULRConfig()) -> Frame:
    """The `ulr` mode (reference implementation; also used on the GL backend)."""
    t0 = time.perf_counter()
    cam = request.camera
    V, F = proxy_mesh(state)
    shadow = _shadow_maps(state, config)
    t_setup = time.perf_counter()
    r = rasterize_mesh(cam, V, F)
    hit = np.nonzero(r.covered.ravel())[0]
    n_px = cam.width * cam.height
    uv = pixel_grid(cam.width, cam.height)[hit]
    pts = cam.backproject(uv, r.depth.ravel()[hit].astype(np.float64))
    t_proxy = time.perf_counter()
    images = state.package.images
    cand = [i for i in range(len(images)) if i not in request.exclude]
    pen = np.full((len(cand), len(hit)), np.inf)
    cols = np.zeros((len(cand), len(hit), 3), np.float32)
    for j, i in enumerate(cand):
        c_full = images[i].camera
        src_uv, z = c_full.project(pts)
        col, inside = sample_photo(images[i].photo, src_uv)
        sc, smap = shadow[i]
        suv, _ = sc.project(pts)
        h, w = smap.shape
        with np.errstate(invalid="ignore"):
            sx = np.clip(np.round(np.nan_to_num(suv[:, 0], nan=-1)), -1, w).astype(np.int64)
            sy = np.clip(np.round(np.nan_to_num(suv[:, 1], nan=-1)), -1, h).astype(np.int64)
        in_map = (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
        occluder = np.full(len(pts), np.inf)
        occluder[in_map] = smap[sy[in_map], sx[in_map]]
        visible = inside & (z > 0) & (z <= occluder * (1.0 + config.visibility_tolerance))
        p = ulr_penalties(pts, cam.center, c_full.center, config.resolution_weight)
        pen[j] = np.where(visible, p, np.inf)
        cols[j] = col
    wts = ulr_weights(pen, config.k)
    rgb_hit = np.einsum("np,npc->pc", wts.astype(np.float32), cols)
    covered_hit = wts.sum(0) > 0
    rgb = np.zeros((n_px, 3), np.float32)
    covered = np.zeros(n_px, bool)
    rgb[hit] = rgb_hit
    covered[hit] = covered_hit
    used = sorted({cand[j] for j in range(len(cand)) if (wts[j] > 0).any()})
    t_end = time.perf_counter()
    stats = {
        "cameras_used": used,
        "n_triangles": int(len(F)),
        "timings_ms": {
            "select": (t_setup - t0) * 1e3,
            "proxy": (t_proxy - t_setup) * 1e3,
            "blend": (t_end - t_proxy) * 1e3,
        },
    }
    return to_frame(rgb, covered, cam, stats, state.config)
