"""densify: semi-dense multi-view stereo → a z-depth map per registered image (0 = no estimate).

CPU path (default, per image so a queue can fan it out): a plane sweep at half resolution.
- planes: `num_planes` fronto-parallel planes of the reference camera, uniform in inverse depth over
  the depth range of the SfM points the image observes, widened by `depth_margin`;
- ground planes (multi-direction sweep, Gallup et al. 2007): the ground seen from standing height is
  too slanted for a fronto-parallel 7×7 window (it shears by ~1 px per row), so a ground plane is fitted
  to the few ground pixels the fronto sweep matches (`fit_ground`: normal within `ground_max_tilt_deg`
  of the cameras' mean up direction, densest bin of plane offsets) and `ground_planes` planes parallel
  to it are swept too; each pixel keeps the better-scoring sweep;
- neighbours: the `num_neighbors` views sharing the most SfM points, weighted by the triangulation
  angle (views closer than ~`min_angle_deg` count less);
- cost: 7×7 ZNCC (box filters) of the reference against each neighbour warped by the plane's
  homography; per plane the mean of the best `best_k` neighbours (occlusion robustness);
- winner-take-all, kept only where the best score ≥ `min_zncc` and the reference window has texture
  (std ≥ `min_texture`); parabola fit over the neighbouring planes for sub-plane depth;
- fattening guards: a window straddling a foreground edge gives the background the foreground's
  depth, so pixels near a depth discontinuity (`discontinuity_*`; on the ground, a jump in the winning
  ground plane's distance rather than in z-depth, which changes up to ~20 % per row there) and
  fronto-parallel winners within `texture_margin` of a textureless window (a blank wall beside a pole:
  no discontinuity to see) get no depth;
- `merge` then applies multi-view geometric consistency: a pixel survives when at least
  `min_consistent` of its neighbours' depth maps agree within `consistency_tol` (relative depth; the
  neighbour's depth is looked up bilinearly in inverse depth, exact on any plane, so slanted surfaces
  are not rejected for their per-pixel depth change).
Textureless walls, sky and vegetation (inconsistent or low-score) therefore stay mostly empty. On the
synthetic street (12 photos, known cameras) the MVS samples are 0.16 % off (median), 1.5 % of them
> 10 % off; ground pixels with depth 0.5 % → 4.1 % and car pixels 0.6 % → 2.7 % against the sweep
without ground planes and with `texture_margin` 3 (docs/method.md, "MVS coverage").

CUDA path: with `pycolmap.has_cuda` (and `use_cuda`), COLMAP's patch-match stereo over the whole set.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from worker.artifacts import Calibration, DenseDepth, Ingested
from worker.pipeline import Stage

log = logging.getLogger(__name__)

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class Config:
    num_planes: int = 128
    """Depth hypotheses, uniform in inverse depth."""
    num_neighbors: int = 4
    """Neighbour views each image is matched against."""
    best_k: int = 2
    """Per plane, the cost is the mean ZNCC of the best `best_k` neighbours."""
    window: int = 7
    """ZNCC window side (pixels at the cost resolution)."""
    scale: float = 0.5
    """Cost resolution relative to the working resolution."""
    min_zncc: float = 0.8
    """Winner-take-all confidence threshold on the aggregated ZNCC."""
    min_texture: float = 0.01
    """Minimum grey-level std (0–1 scale) in the reference window: flatter pixels get no depth."""
    texture_margin: int = 1
    """Pixels (cost resolution) within this distance of a textureless window get no depth (0 = off):
    their window straddles texture and blank, and matches at the textured side's depth. 3 emptied the
    weakly textured cars of the synthetic street (raw coverage 8 % vs 27 % with 0; their samples are
    then < 1 % > 10 % off) and, for the depth synthesis, left their superpixels to borrow façade depth;
    1 keeps the street's MVS samples at 1.5 % > 10 % off (3: 1.05 %), see docs/method.md."""
    depth_margin: float = 0.25
    """Depth range = SfM depth percentiles widened by this fraction at both ends."""
    min_angle_deg: float = 5.0
    """Neighbours with a smaller median triangulation angle are weighted down proportionally."""
    discontinuity_tol: float = 0.05
    """Depth jumps between adjacent pixels larger than this (relative) mark a discontinuity; pixels
    within half a ZNCC window of one are dropped (the window straddles both sides: foreground fattening).
    0 disables."""
    discontinuity_radius: int = 5
    """Pixels (at the cost resolution) dropped either side of a discontinuity. Half a window (3) leaves
    ~3.5 % of samples > 10 % off on the synthetic street (fattened foreground); 5 gives ~2.5 %."""
    ground_planes: int = 32
    """Extra sweep with planes parallel to the ground (0 = off): the ground seen from a standing camera
    is so slanted that a fronto-parallel 7×7 window shears by ~1 px per row at half resolution and
    matches nowhere (Gallup et al. 2007, multi-direction plane sweep). The ground plane is fitted to the
    few ground pixels the fronto-parallel sweep does match (`fit_ground`; the SfM cloud has almost no
    ground points: SIFT fails there too), with its normal within `ground_max_tilt_deg` of the cameras'
    mean up direction; planes are uniform in inverse distance within ±`ground_range` of its distance."""
    ground_range: float = 0.15
    """Relative half-range of the ground-parallel planes' distances around the fitted ground."""
    ground_max_tilt_deg: float = 5.0
    """Largest angle between the fitted ground normal and the cameras' mean up direction."""
    ground_min_points: int = 100
    """Confident fronto-parallel pixels (cost resolution) the ground plane must explain, else no ground
    sweep."""
    min_consistent: int = 2
    """Geometric consistency: neighbours that must agree for a pixel to be kept."""
    consistency_tol: float = 0.01
    """Relative depth difference under which a neighbour agrees."""
    use_cuda: bool = True
    """Use COLMAP patch-match stereo when pycolmap has CUDA."""


@dataclass
class SweepResult:
    """One image's raw plane-sweep output at the cost resolution (before consistency)."""

    depth: F32
    """(h, w) z-depth, 0 where not confident."""
    score: F32
    """(h, w) aggregated ZNCC of the winning plane."""
    camera: Camera
    """Camera at the cost resolution."""
    neighbors: list[int]


# --- neighbour selection and depth range --------------------------------------------------------


def select_neighbors(i: int, calib: Calibration, count: int, min_angle_deg: float) -> list[int]:
    """Up to `count` registered views sharing the most SfM points with view i, angle-weighted."""
    cam_i = calib.cameras[i]
    if cam_i is None:
        return []
    pts_i = calib.observations[i][0]
    scores: list[tuple[float, int]] = []
    for j, cam_j in enumerate(calib.cameras):
        if j == i or cam_j is None:
            continue
        shared = np.intersect1d(pts_i, calib.observations[j][0], assume_unique=False)
        if len(shared) < 8:
            continue
        X = calib.points[shared]
        a = X - cam_i.center
        b = X - cam_j.center
        cosang = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
        angle = math.degrees(float(np.median(np.arccos(np.clip(cosang, -1, 1)))))
        scores.append((len(shared) * min(angle / min_angle_deg, 1.0), j))
    scores.sort(reverse=True)
    return [j for _, j in scores[:count]]


def depth_range(i: int, calib: Calibration, margin: float) -> tuple[float, float] | None:
    """(near, far) z-depth of view i from the SfM points it observes, widened by `margin`."""
    cam = calib.cameras[i]
    idx = calib.observations[i][0]
    if cam is None or len(idx) < 8:
        return None
    z = cam.world_to_camera(calib.points[idx])[:, 2]
    z = z[z > 0]
    if len(z) < 8:
        return None
    near, far = np.percentile(z, [1, 99])
    return float(near) * (1 - margin), float(far) * (1 + margin)


def camera_up(calib: Calibration) -> NDArray[np.float64] | None:
    """World up direction guessed from the cameras: minus the mean of their image-down (y) axes."""
    cams = [c for c in calib.cameras if c is not None]
    if not cams:
        return None
    up = -np.mean([c.R[1] for c in cams], axis=0)
    norm = float(np.linalg.norm(up))
    return up / norm if norm > 1e-9 else None


def fit_ground(points: NDArray[np.float64], up: NDArray[np.float64], max_tilt_deg: float,
               min_points: int, bin_width: float = 0.02) -> tuple[NDArray[np.float64], float] | None:
    """Ground plane n·x = c (c > 0: distance below the camera, n pointing away from it) through the
    most points of `points` ((N, 3) in camera coordinates, here the fronto-parallel sweep's confident
    pixels): for normals tilted from `up` (camera coordinates) by up to `max_tilt_deg` (a grid over
    pitch and roll), the densest bin of log(n·x) over points below the camera (bins `bin_width` wide,
    ~2 % of the distance); vertical surfaces spread along n·x, the ground piles up in one bin. Refined
    by least squares on the bin's points. None when the best bin holds fewer than `min_points`."""
    X = np.asarray(points, np.float64).reshape(-1, 3)
    if len(X) < min_points or min_points < 3:
        return None
    down = -np.asarray(up, np.float64) / max(float(np.linalg.norm(up)), 1e-12)
    # tangent axes: roll about the camera z axis' projection, pitch about the camera x axis
    ax = np.cross(down, [0.0, 0.0, 1.0])
    ax = ax / np.linalg.norm(ax) if np.linalg.norm(ax) > 1e-6 else np.array([1.0, 0.0, 0.0])
    ay = np.cross(down, ax)
    tilt = math.radians(max_tilt_deg)
    pitch = np.linspace(-tilt, tilt, max(3, 2 * round(max_tilt_deg / 2.0) + 1))
    roll = np.linspace(-tilt / 2, tilt / 2, max(3, 2 * round(max_tilt_deg / 5.0) + 1))
    P, Q = np.meshgrid(pitch, roll, indexing="ij")
    normals = (down[None] + np.tan(P.reshape(-1))[:, None] * ay + np.tan(Q.reshape(-1))[:, None] * ax)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    c = X @ normals.T  # (N, normals)
    with np.errstate(divide="ignore", invalid="ignore"):
        bins = np.floor(np.log(np.where(c > 0, c, np.nan)) / bin_width)
    best_count, best = 0, None
    for k in range(len(normals)):
        b = bins[:, k]
        b = b[np.isfinite(b)].astype(np.int64)
        if len(b) == 0:
            continue
        lo = int(b.min())
        counts = np.bincount(b - lo)
        i = int(np.argmax(counts))
        if counts[i] > best_count:
            best_count, best = int(counts[i]), (k, float(np.exp((i + lo + 0.5) * bin_width)))
    if best is None or best_count < min_points:
        return None
    k, c0 = best
    n = normals[k]
    sel = X[np.abs(X @ n - c0) <= bin_width * c0]
    if len(sel) >= 3:  # least-squares refinement, kept within the tilt limit
        mean = sel.mean(0)
        nn = np.linalg.svd(sel - mean, full_matrices=False)[2][-1]
        nn = nn * (1.0 if nn @ down >= 0 else -1.0)
        if nn @ down >= math.cos(tilt) and nn @ mean > 0:
            n, c0 = nn, float(nn @ mean)
    return n, c0


# --- plane sweep ------------------------------------------------------------------------------


def _gray(rgb: NDArray[np.uint8], size: tuple[int, int]) -> F32:
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    if g.shape[::-1] != size:
        g = np.asarray(cv2.resize(g, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
    return g


def plane_homography(ref: Camera, src: Camera, depth: float,
                     normal: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Homography mapping reference pixels to source pixels for the plane n·x_ref = depth (reference
    camera coordinates; n defaults to (0, 0, 1): the fronto-parallel plane z_ref = depth)."""
    R_rel = src.R @ ref.R.T
    t_rel = src.t - R_rel @ ref.t
    n = np.array([0.0, 0.0, 1.0]) if normal is None else np.asarray(normal, np.float64)
    return src.K @ (R_rel + np.outer(t_rel, n) / depth) @ np.linalg.inv(ref.K)


def top_k_mean(values: F32, k: int) -> F32:
    """Mean of the k largest of (n, h, w) along axis 0, by k passes of compare-swaps (np.partition
    along a short axis is ~20× slower). Reorders `values` in place."""
    n = len(values)
    if k >= n:
        return values.mean(0)
    for i in range(k):
        for j in range(n - 1, i, -1):  # bubble the largest remaining value up to position i
            hi = np.maximum(values[j - 1], values[j])
            np.minimum(values[j - 1], values[j], out=values[j])
            values[j - 1] = hi
    return values[:k].mean(0)


def _sweep(ref_img: F32, mI: F32, varI: F32, ref: Camera, srcs: list[tuple[F32, Camera]],
           inv: NDArray[np.float64], normal: NDArray[np.float64] | None, row0: int,
           config: Config) -> tuple[F32, F32, NDArray[np.bool_]]:
    """Sweep the planes n·x_ref = 1/inv[p] over reference rows [row0, h) → (best aggregated ZNCC,
    sub-plane refined inverse plane distance, winner not at the first/last plane), each (h − row0, w)."""
    h, w = ref_img.shape
    ref_img, mI, varI = ref_img[row0:], mI[row0:], varI[row0:]
    hc = h - row0
    win = (config.window, config.window)
    box = lambda a: cv2.boxFilter(a, cv2.CV_32F, win, borderType=cv2.BORDER_REFLECT)  # noqa: E731
    shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, float(row0)], [0.0, 0.0, 1.0]])  # crop → full rows
    # running winner-take-all (no cost volume): best score, its plane, and the scores of the planes
    # either side of it for the parabola refinement
    score = np.full((hc, w), -np.inf, np.float32)
    best = np.zeros((hc, w), np.int32)
    s0 = np.full((hc, w), -1.0, np.float32)
    s2 = np.full((hc, w), -1.0, np.float32)
    prev = np.full((hc, w), -1.0, np.float32)
    k = min(config.best_k, len(srcs))
    costs = np.empty((len(srcs), hc, w), np.float32)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for p, invd in enumerate(inv):
        for s, (img, cam) in enumerate(srcs):
            H = plane_homography(ref, cam, 1.0 / invd, normal) @ shift
            # grey levels are shifted to [1, 2] so that the zero border marks pixels outside the view
            J = cv2.warpPerspective(img, H, (w, hc), flags=flags, borderMode=cv2.BORDER_CONSTANT,
                                    borderValue=0.0)
            valid = J > 0.999
            J = J - 1.0
            mJ = box(J)
            varJ = np.maximum(box(J * J) - mJ * mJ, 0)
            cov = box(ref_img * J) - mI * mJ
            zncc = cov / np.sqrt(varI * varJ + 1e-10)
            zncc[~valid | (varJ < 1e-6)] = -1.0
            costs[s] = zncc
        cur = top_k_mean(costs, k)
        just_before = best == p - 1
        s2[just_before] = cur[just_before]
        better = cur > score
        score[better] = cur[better]
        best[better] = p
        s0[better] = prev[better]
        s2[better] = -1.0
        prev = cur
    interior = (best > 0) & (best < len(inv) - 1)
    denom = s0 - 2 * score + s2
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where(denom < -1e-6, 0.5 * (s0 - s2) / denom, 0.0)
    offset = np.clip(np.nan_to_num(offset), -0.5, 0.5)
    step = inv[1] - inv[0] if len(inv) > 1 else 0.0
    return score, (inv[best] + offset * step).astype(np.float32), interior


def plane_sweep(ref_img: F32, ref: Camera, srcs: list[tuple[F32, Camera]], near: float, far: float,
                config: Config, up: NDArray[np.float64] | None = None) -> tuple[F32, F32, F32]:
    """Plane-sweep stereo of one reference view → ((h, w) depth (0 = none), (h, w) best score,
    (h, w) distance of the winning ground-parallel plane where that sweep won, else 0).

    `ref_img` is grey in [0, 1]; source images are grey shifted to [1, 2] (ZNCC ignores the offset and
    the warp's zero border then marks pixels that fall outside the source view). With `up` (the world up
    direction in reference camera coordinates) and `config.ground_planes` > 1, a ground plane is fitted
    to the fronto-parallel sweep's confident pixels (`fit_ground`) and, when found, planes parallel to it
    are swept too over the rows where they lie in front of the camera; each pixel keeps whichever sweep
    scored higher.
    """
    h, w = ref_img.shape
    win = (config.window, config.window)
    box = lambda a: cv2.boxFilter(a, cv2.CV_32F, win, borderType=cv2.BORDER_REFLECT)  # noqa: E731
    mI: F32 = np.asarray(box(ref_img), np.float32)
    varI: F32 = np.asarray(np.maximum(box(ref_img * ref_img) - mI * mI, 0), np.float32)
    textured = own_texture = varI >= config.min_texture**2
    if config.texture_margin > 0:
        # a window only partly textured matches at the depth of its textured part: a blank wall beside a
        # pole inherits the pole's depth, with no discontinuity to reveal it (the wall has no depth);
        # so pixels within `texture_margin` of a textureless window are dropped too
        r = config.texture_margin
        blank = (~textured).astype(np.uint8)
        # (not for ground-parallel winners: their window's textured part lies on the same ground plane)
        textured = textured & (cv2.dilate(blank, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) == 0)
    inv = np.linspace(1.0 / near, 1.0 / far, config.num_planes)
    score, inv_depth, interior = _sweep(ref_img, mI, varI, ref, srcs, inv, None, 0, config)
    keep = interior & (inv_depth > 0)
    depth = np.where(keep, 1.0 / np.where(inv_depth > 0, inv_depth, 1.0), 0.0).astype(np.float32)
    ground_dist = np.zeros((h, w), np.float32)
    ground = None
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    Kinv = np.linalg.inv(ref.K)
    if up is not None and config.ground_planes > 1:
        conf = keep & textured & (score >= config.min_zncc)
        cy, cx = np.nonzero(conf)
        stride = max(1, len(cy) // 20000)
        cy, cx = cy[::stride], cx[::stride]
        rays = np.column_stack([cx, cy, np.ones(len(cx))]) @ Kinv.T
        points = np.asarray(rays * depth[cy, cx, None], np.float64)
        min_points = max(3, config.ground_min_points // stride)
        ground = fit_ground(points, up, config.ground_max_tilt_deg, min_points)
    if ground is not None:
        n, c = ground
        log.debug("densify: ground plane n=%s at %.3g", np.round(n, 3), c)
        # n · K⁻¹(u, v, 1): z-depth on the plane n·x = c is c / that (a ray toward the plane has it > 0)
        nray = (n @ Kinv[:, 0]) * xs + (n @ Kinv[:, 1]) * ys + n @ Kinv[:, 2]
        lo = 1.0 / (c * (1 + config.ground_range))
        # rows where some pixel sees the farthest swept plane closer than the far end of the range
        hits = (nray > 0) & (c * (1 + config.ground_range) / np.maximum(nray, 1e-12) < far)
        rows = np.nonzero(hits.any(1))[0]
        if len(rows):
            row0 = max(0, int(rows[0]) - config.window)
            ginv = np.linspace(1.0 / (c * (1 - config.ground_range)), lo, config.ground_planes)
            gscore, ginvd, ginterior = _sweep(ref_img, mI, varI, ref, srcs, ginv, n, row0, config)
            gdist = 1.0 / np.where(ginvd > 0, ginvd, 1.0)
            gdepth = gdist / np.maximum(nray[row0:], 1e-12)
            win_g = ginterior & (ginvd > 0) & hits[row0:] & (gscore > score[row0:])
            score[row0:] = np.where(win_g, gscore, score[row0:])
            depth[row0:] = np.where(win_g, gdepth, depth[row0:])
            keep[row0:] |= win_g
            ground_dist[row0:] = np.where(win_g, gdist, 0.0)
    keep &= np.where(ground_dist > 0, own_texture, textured) & (score >= config.min_zncc)
    depth = np.where(keep, depth, 0.0).astype(np.float32)
    return depth, score.astype(np.float32), np.where(keep, ground_dist, 0.0).astype(np.float32)


def drop_discontinuities(depth: F32, tol: float, radius: int, ground_dist: F32 | None = None) -> F32:
    """Zero the pixels within `radius` of a depth jump > `tol` (relative) between 4-neighbours.

    `ground_dist` (> 0 where the ground-parallel sweep won: the winning plane's distance) exempts pairs
    of such pixels whose plane distances agree within `tol`: on the slanted ground the z-depth itself
    changes by up to ~20 % per row at half resolution without any discontinuity."""
    if tol <= 0 or radius <= 0:
        return depth
    lim = math.log1p(tol)

    def logs(a: F32) -> NDArray[np.float64]:
        with np.errstate(divide="ignore"):
            return np.where(a > 0, np.log(np.maximum(a, 1e-30)), np.nan)

    logd = logs(depth)
    logg = logs(ground_dist) if ground_dist is not None else None
    jump = np.zeros(depth.shape, bool)
    for axis in (1, 0):
        a, b = (logd[:, 1:], logd[:, :-1]) if axis == 1 else (logd[1:, :], logd[:-1, :])
        with np.errstate(invalid="ignore"):
            j = np.abs(a - b) > lim  # NaN (a side without depth) compares False
            if logg is not None:
                ga, gb = (logg[:, 1:], logg[:, :-1]) if axis == 1 else (logg[1:, :], logg[:-1, :])
                j &= ~(np.abs(ga - gb) <= lim)  # same ground-parallel plane: slant, not a jump
        if axis == 1:
            jump[:, 1:] |= j
            jump[:, :-1] |= j
        else:
            jump[1:, :] |= j
            jump[:-1, :] |= j
    near = cv2.dilate(jump.astype(np.uint8), np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)) > 0
    return np.where(near, 0, depth).astype(np.float32)


def sweep_image(config: Config, i: int, ingest: Ingested, calibrate: Calibration) -> SweepResult | None:
    """Per-image part: the raw plane sweep of view i (None when unregistered or without range)."""
    cam_full = calibrate.cameras[i]
    if cam_full is None:
        return None
    H, W = ingest.images[i].shape[:2]
    size = (max(8, round(W * config.scale)), max(8, round(H * config.scale)))
    cam = cam_full.scaled(*size)
    neighbors = select_neighbors(i, calibrate, config.num_neighbors, config.min_angle_deg)
    rng = depth_range(i, calibrate, config.depth_margin)
    if not neighbors or rng is None:
        log.warning("densify: %s has no usable neighbour views or depth range; no MVS depth",
                    ingest.names[i])
        z = np.zeros((size[1], size[0]), np.float32)
        return SweepResult(depth=z, score=z.copy(), camera=cam, neighbors=neighbors)
    srcs = []
    for j in neighbors:
        cj = calibrate.cameras[j]
        assert cj is not None
        Hj, Wj = ingest.images[j].shape[:2]
        sj = (max(8, round(Wj * config.scale)), max(8, round(Hj * config.scale)))
        srcs.append((_gray(ingest.images[j], sj) + 1.0, cj.scaled(*sj)))  # see plane_sweep
    up = camera_up(calibrate)
    depth, score, ground_dist = plane_sweep(_gray(ingest.images[i], size), cam, srcs, rng[0], rng[1],
                                            config, None if up is None else cam.R @ up)
    depth = drop_discontinuities(depth, config.discontinuity_tol, config.discontinuity_radius, ground_dist)
    log.info("densify: %s raw %d px (%d neighbours, depth %.3g–%.3g)", ingest.names[i],
             int((depth > 0).sum()), len(neighbors), rng[0], rng[1])
    return SweepResult(depth=depth, score=score, camera=cam, neighbors=neighbors)


# --- geometric consistency ----------------------------------------------------------------------


def lookup_depth(depth: F32, uv: NDArray[np.float64]) -> NDArray[np.float32]:
    """Depth of map `depth` at sub-pixel positions `uv` ((N, 2), pixel centres at integers; 0 outside or
    where there is none): bilinear in inverse depth where all four taps have depth (exact on any plane,
    so a slanted ground whose depth changes 10–20 % per pixel still compares within 1 %), else the
    nearest pixel's depth."""
    h, w = depth.shape
    out = np.zeros(len(uv), np.float32)
    fin = np.isfinite(uv).all(1)
    u = np.where(fin, uv[:, 0], -10.0)
    v = np.where(fin, uv[:, 1], -10.0)
    ui, vi = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    out[inside] = depth[vi[inside], ui[inside]]
    x0, y0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    four = (x0 >= 0) & (x0 + 1 < w) & (y0 >= 0) & (y0 + 1 < h)
    idx = np.nonzero(four)[0]
    x0, y0 = x0[idx], y0[idx]
    taps = np.stack([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]])
    ok = (taps > 0).all(0)
    fx, fy = (u[idx] - x0)[ok], (v[idx] - y0)[ok]
    inv = 1.0 / taps[:, ok].astype(np.float64)
    interp = ((1 - fx) * (1 - fy) * inv[0] + fx * (1 - fy) * inv[1] + (1 - fx) * fy * inv[2]
              + fx * fy * inv[3])
    out[idx[ok]] = (1.0 / interp).astype(np.float32)
    return out


def consistency_count(part: SweepResult, others: dict[int, SweepResult], tol: float) -> NDArray[np.int32]:
    """(h, w) number of neighbour depth maps agreeing with each valid pixel within `tol` (relative)."""
    h, w = part.depth.shape
    count = np.zeros((h, w), np.int32)
    ys, xs = np.nonzero(part.depth > 0)
    if len(ys) == 0:
        return count
    uv_ref = np.column_stack([xs, ys]).astype(np.float64)
    X = part.camera.backproject(uv_ref, part.depth[ys, xs].astype(np.float64))
    for j in part.neighbors:
        other = others.get(j)
        if other is None:
            continue
        uv, z = other.camera.project(X)
        dj = lookup_depth(other.depth, np.where((z > 0)[:, None], uv, np.nan))
        agree = (z > 0) & (dj > 0) & (np.abs(z - dj) <= tol * np.maximum(dj, 1e-12))
        count[ys[agree], xs[agree]] += 1
    return count


def merge_depths(config: Config, parts: list[SweepResult | None], ingest: Ingested,
                 calibrate: Calibration) -> DenseDepth:
    """Apply geometric consistency and upsample every depth map to the working resolution."""
    by_index = {i: p for i, p in enumerate(parts) if p is not None}
    out: list[NDArray[np.float32] | None] = []
    for i, part in enumerate(parts):
        if part is None:
            out.append(None)
            continue
        count = consistency_count(part, by_index, config.consistency_tol)
        kept = np.where(count >= config.min_consistent, part.depth, 0).astype(np.float32)
        H, W = ingest.images[i].shape[:2]
        full: NDArray[np.float32] = np.asarray(cv2.resize(kept, (W, H), interpolation=cv2.INTER_NEAREST),
                                                dtype=np.float32)
        log.info("densify: %s keeps %d of %d px after consistency", ingest.names[i],
                 int((kept > 0).sum()), int((part.depth > 0).sum()))
        out.append(full)
    return DenseDepth(depth=out, method="plane_sweep")


# --- CUDA path ------------------------------------------------------------------------------------


def read_colmap_array(path: Path) -> NDArray[np.float32]:
    """Read a COLMAP dense .bin array ("width&height&channels&" header then float32, column-major)."""
    with open(path, "rb") as f:
        header = b""
        while header.count(b"&") < 3:
            header += f.read(1)
        w, h, c = (int(x) for x in header.split(b"&")[:3])
        data = np.fromfile(f, np.float32)
    return data.reshape((c, h, w)).transpose(1, 2, 0).squeeze(-1) if c == 1 else \
        data.reshape((c, h, w)).transpose(1, 2, 0)


def run_patch_match(config: Config, ingest: Ingested, calibrate: Calibration, out_dir: Path) -> DenseDepth:
    """COLMAP patch-match stereo (needs pycolmap built with CUDA) over the registered images."""
    # lazy: optional dependency here — only this CUDA path needs pycolmap, the plane sweep runs without it
    import pycolmap

    cache = Path(out_dir) / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="densify-", dir=cache))
    try:
        image_dir, sparse, dense = work / "images", work / "sparse", work / "dense"
        image_dir.mkdir()
        sparse.mkdir()
        rec = pycolmap.Reconstruction()
        for i, (name, cam) in enumerate(zip(ingest.names, calibrate.cameras, strict=True)):
            if cam is None:
                continue
            cv2.imwrite(str(image_dir / name), cv2.cvtColor(ingest.images[i], cv2.COLOR_RGB2BGR))
            K = cam.K
            pcam = pycolmap.Camera.create_from_model_name(i + 1, "PINHOLE", 0.0, cam.width, cam.height)
            pcam.params = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
            rec.add_camera_with_trivial_rig(pcam)
            idx, xy = calibrate.observations[i]
            img = pycolmap.Image(name=name, keypoints=xy + 0.5, camera_id=i + 1, image_id=i + 1)
            rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(cam.R), cam.t))
        rec.write(str(sparse))
        pycolmap.undistort_images(str(dense), str(sparse), str(image_dir))
        pycolmap.patch_match_stereo(str(dense))
        out: list[NDArray[np.float32] | None] = []
        for i, name in enumerate(ingest.names):
            f = dense / "stereo" / "depth_maps" / f"{name}.geometric.bin"
            if calibrate.cameras[i] is None or not f.exists():
                out.append(None if calibrate.cameras[i] is None else
                           np.zeros(ingest.images[i].shape[:2], np.float32))
                continue
            d = read_colmap_array(f)
            H, W = ingest.images[i].shape[:2]
            if d.shape != (H, W):
                d = np.asarray(cv2.resize(d, (W, H), interpolation=cv2.INTER_NEAREST), np.float32)
            out.append(np.maximum(d, 0).astype(np.float32))
        return DenseDepth(depth=out, method="patch_match")
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _count(ingest: Ingested, calibrate: Calibration) -> int:
    return len(ingest.names)


def stage(config: Config) -> Stage:
    try:
        # lazy: optional dependency here — without pycolmap (or its CUDA build) the stage plane-sweeps
        import pycolmap

        cuda = bool(pycolmap.has_cuda) and config.use_cuda
    except ImportError:
        cuda = False
    if cuda:
        def run(config: Config, ingest: Ingested, calibrate: Calibration, out_dir: Path) -> Any:
            return run_patch_match(config, ingest, calibrate, out_dir)

        return Stage(name="densify", config=config, deps=("ingest", "calibrate", "out_dir"), run=run,
                     version="1-cuda")
    return Stage(name="densify", config=config, deps=("ingest", "calibrate"), per_image=sweep_image,
                 merge=merge_depths, count=_count, version="2")
