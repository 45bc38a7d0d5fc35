"""Baseline `nearest`: the nearest photo projected onto a fitted plane, cross-faded between the two
nearest photos by distance (Street-View-like navigation).

Per input image a plane is fitted (RANSAC, then least squares on the inliers) to the reconstructed
points seen by that camera — the image's SfM/MVS depth samples back-projected. A novel pixel's ray is
intersected with that plane and the point is projected into the photo. The two input cameras whose
centres are nearest the novel centre are drawn and cross-faded with weights inversely proportional to
their distances (w₁ = d₂/(d₁+d₂)); where only one covers a pixel it is used alone.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from proto.package import SOURCE_MVS, SOURCE_SFM, PackageImage
from render.baselines.common import F64, to_frame
from render.types import Frame, RendererState, RenderRequest

log = logging.getLogger(__name__)

MODE = "nearest"


@dataclass(frozen=True)
class NearestConfig:
    """Parameters of the `nearest` baseline."""

    ransac_iterations: int = 300
    """RANSAC hypotheses (3-point planes) per image."""
    inlier_fraction: float = 0.02
    """Inlier threshold: point-plane distance below this fraction of the median sample depth."""
    seed: int = 0
    """RNG seed of RANSAC (deterministic planes)."""


@dataclass(frozen=True)
class Plane:
    """Plane n·x = d in world coordinates, n unit."""

    normal: F64
    offset: float


def fit_plane(points: F64, scale: float, config: NearestConfig = NearestConfig()) -> Plane | None:
    """RANSAC + least-squares plane through (N, 3) points; `scale` sets the inlier threshold
    (config.inlier_fraction · scale). None with fewer than 3 non-collinear finite points."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < 3:
        return None
    rng = np.random.default_rng(config.seed)
    thr = config.inlier_fraction * max(scale, 1e-9)
    best_inliers: NDArray[np.bool_] | None = None
    best_count = 0
    for _ in range(config.ransac_iterations):
        a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-12:
            continue
        n /= nn
        inl = np.abs(pts @ n - n @ a) < thr
        cnt = int(inl.sum())
        if cnt > best_count:
            best_count, best_inliers = cnt, inl
    sel = pts[best_inliers] if best_inliers is not None and best_count >= 3 else pts
    centroid = sel.mean(0)
    _, s, vt = np.linalg.svd(sel - centroid, full_matrices=False)
    if s[1] < 1e-9 * max(s[0], 1e-30):
        return None  # collinear
    n = vt[2]
    return Plane(normal=n, offset=float(n @ centroid))


def image_plane(image: PackageImage, config: NearestConfig = NearestConfig()) -> Plane:
    """The plane of one input image: fitted to its reconstructed samples (all samples when it has
    fewer than 3 reconstructed ones); a fronto-parallel plane at the median depth (or 1 unit) when no
    plane can be fitted."""
    cam = image.camera
    src = np.asarray(image.sample_source)
    rec = (src == SOURCE_SFM) | (src == SOURCE_MVS)
    use = rec if rec.sum() >= 3 else np.ones(len(src), bool)
    xy = np.asarray(image.sample_xy, np.float64)[use]
    z = np.asarray(image.sample_depth, np.float64)[use]
    good = np.isfinite(z) & (z > 0) & np.isfinite(xy).all(1)
    xy, z = xy[good], z[good]
    median = float(np.median(z)) if len(z) else 1.0
    plane = fit_plane(cam.backproject(xy, z), median, config) if len(z) >= 3 else None
    if plane is None:
        n = cam.forward
        return Plane(normal=n, offset=float(n @ (cam.center + median * n)))
    return plane


def project_through_plane(novel: Camera, source: Camera, plane: Plane, uv: F64) -> F64:
    """Pixels `uv` (P, 2) of `novel` → pixels (P, 2) of `source` via their rays' intersection with
    `plane`; NaN where the ray misses the plane (parallel or behind) or the point is behind `source`."""
    rays = novel.pixel_rays(uv)
    c = novel.center
    denom = rays @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (plane.offset - c @ plane.normal) / denom
    ok = np.isfinite(s) & (s > 0) & (np.abs(denom) > 1e-9)
    X = c[None, :] + rays * np.where(ok, s, 0.0)[:, None]
    out, z = source.project(X)
    out[~ok | ~(z > 0)] = np.nan
    return out


def plane_homography(novel: Camera, source: Camera, plane: Plane) -> tuple[F64, F64, F64] | None:
    """The homography H (3×3) taking novel pixels (x, y, 1) to source pixels through `plane`, and two
    linear forms a, b (3,) whose signs on (x, y, 1) tell where it is valid: a > 0 where the novel ray
    hits the plane in front of the novel camera, b > 0 where that point is in front of `source`.
    None when the plane passes through the novel centre (every ray grazes it)."""
    n_c = novel.R @ plane.normal
    d_c = plane.offset + n_c @ novel.t
    if abs(d_c) < 1e-12:
        return None
    R_rel = source.R @ novel.R.T
    t_rel = source.t - R_rel @ novel.t
    K_inv = np.linalg.inv(novel.K)
    M = R_rel + np.outer(t_rel, n_c) / d_c
    H = source.K @ M @ K_inv
    # ray x → X_c = z·K⁻¹x with z = d_c / (n_c·K⁻¹x): in front iff (n_c·K⁻¹x)·d_c > 0
    a = np.sign(d_c) * (n_c @ K_inv)
    # source depth = z · (M[2]·K⁻¹x): positive iff additionally M[2]·K⁻¹x > 0 (z > 0 where a > 0)
    b = M[2] @ K_inv
    return H, a, b


def warp_through_plane(
    photo: NDArray[np.uint8], novel: Camera, source: Camera, plane: Plane
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """The photo of `source` seen from `novel` through `plane`: colours (H·W, 3) in [0, 1] and the
    (H·W,) mask of novel pixels it covers (cv2.warpPerspective with the plane homography)."""
    w, h = novel.width, novel.height
    hom = plane_homography(novel, source, plane)
    if hom is None:
        return np.zeros((w * h, 3), np.float32), np.zeros(w * h, bool)
    H, a, b = hom
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    valid = (a[0] * xs + a[1] * ys + a[2] > 0) & (b[0] * xs + b[1] * ys + b[2] > 0)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    col = cv2.warpPerspective(photo, H, (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    ph, pw = photo.shape[:2]
    # inside the photo: the source position within [−0.5, size − 0.5]
    den = H[2, 0] * xs + H[2, 1] * ys + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        sx = (H[0, 0] * xs + H[0, 1] * ys + H[0, 2]) / den
        sy = (H[1, 0] * xs + H[1, 1] * ys + H[1, 2]) / den
    valid &= (
        np.isfinite(sx) & np.isfinite(sy) & (sx >= -0.5) & (sx <= pw - 0.5) & (sy >= -0.5) & (sy <= ph - 0.5)
    )
    return col.reshape(-1, 3).astype(np.float32) / 255.0, valid.ravel()


def _planes(state: RendererState, config: NearestConfig) -> list[Plane]:
    cache = state.cache.setdefault(MODE, {})
    if "planes" not in cache:
        cache["planes"] = [image_plane(im, config) for im in state.package.images]
    planes: list[Plane] = cache["planes"]
    return planes


def nearest_two(images: list[PackageImage], cam: Camera, exclude: frozenset[int]) -> tuple[list[int], F64]:
    """The (at most) two usable photos whose centres are nearest the novel camera's, nearest first
    (ties by index), and their distances."""
    candidates = [i for i in range(len(images)) if i not in exclude]
    if not candidates:
        return [], np.zeros(0)
    dists = np.array([np.linalg.norm(images[i].camera.center - cam.center) for i in candidates])
    order = np.lexsort((np.array(candidates), dists))[:2]
    return [candidates[j] for j in order], dists[order]


def render_nearest(
    state: RendererState, request: RenderRequest, config: NearestConfig = NearestConfig()
) -> Frame:
    """The `nearest` mode (reference implementation; also used on the GL backend)."""
    t0 = time.perf_counter()
    cam = request.camera
    images = state.package.images
    planes = _planes(state, config)
    t_setup = time.perf_counter()
    chosen, d = nearest_two(images, cam, request.exclude)
    n_px = cam.width * cam.height
    if not chosen:
        return to_frame(
            np.zeros((n_px, 3), np.float32), np.zeros(n_px, bool), cam, {"cameras_used": [], "timings_ms": {}}
        )
    colors, valids = [], []
    for i in chosen:
        col, inside = warp_through_plane(images[i].photo, cam, images[i].camera, planes[i])
        colors.append(col)
        valids.append(inside)
    if len(chosen) == 2:
        total = d[0] + d[1]
        w0 = 0.5 if total <= 1e-12 else float(d[1] / total)
        w = np.stack([np.full(n_px, w0), np.full(n_px, 1.0 - w0)])
        v = np.stack(valids)
        w = np.where(v, w, 0.0)
        s = w.sum(0)
        w = np.where(s > 0, w / np.maximum(s, 1e-12), 0.0)
        rgb = (w[0, :, None] * colors[0] + w[1, :, None] * colors[1]).astype(np.float32)
        covered = np.asarray(v.any(0), dtype=bool)
    else:
        rgb, covered = colors[0], valids[0]
    t_end = time.perf_counter()
    stats = {
        "cameras_used": chosen,
        "n_triangles": 0,
        "timings_ms": {"select": (t_setup - t0) * 1e3, "warp": (t_end - t_setup) * 1e3},
    }
    return to_frame(rgb, covered, cam, stats, state.config)
