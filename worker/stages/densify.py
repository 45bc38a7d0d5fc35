"""densify: semi-dense multi-view stereo → a z-depth map per registered image (0 = no estimate).

CPU path (default, per image so a queue can fan it out): a plane sweep at half resolution.
- planes: `num_planes` fronto-parallel planes of the reference camera, uniform in inverse depth over
  the depth range of the SfM points the image observes, widened by `depth_margin`;
- neighbours: the `num_neighbors` views sharing the most SfM points, weighted by the triangulation
  angle (views closer than ~`min_angle_deg` count less);
- cost: 7×7 ZNCC (box filters) of the reference against each neighbour warped by the plane's
  homography; per plane the mean of the best `best_k` neighbours (occlusion robustness);
- winner-take-all, kept only where the best score ≥ `min_zncc` and the reference window has texture
  (std ≥ `min_texture`); parabola fit over the neighbouring planes for sub-plane depth;
- fattening guards: a window straddling a foreground edge gives the background the foreground's
  depth, so pixels near a depth discontinuity (`discontinuity_*`) and pixels within
  `texture_margin` of a textureless window (a blank wall beside a pole: no discontinuity to see)
  get no depth. On the synthetic street (12 photos, known cameras) this takes the share of > 10 %
  errors from 5.9 % to 1.2 %, at the cost of about half the (weakly textured) coverage;
- `merge` then applies multi-view geometric consistency: a pixel survives when at least
  `min_consistent` of its neighbours' depth maps agree within `consistency_tol` (relative depth).
Textureless walls, sky and vegetation (inconsistent or low-score) therefore stay mostly empty.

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
    texture_margin: int = 3
    """Pixels (cost resolution) within this distance of a textureless window get no depth (0 = off):
    their window straddles texture and blank, and matches at the textured side's depth."""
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


# --- plane sweep ------------------------------------------------------------------------------


def _gray(rgb: NDArray[np.uint8], size: tuple[int, int]) -> F32:
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    if g.shape[::-1] != size:
        g = np.asarray(cv2.resize(g, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
    return g


def plane_homography(ref: Camera, src: Camera, depth: float) -> NDArray[np.float64]:
    """Homography mapping reference pixels to source pixels for the plane z_ref = depth."""
    R_rel = src.R @ ref.R.T
    t_rel = src.t - R_rel @ ref.t
    n = np.array([0.0, 0.0, 1.0])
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


def plane_sweep(ref_img: F32, ref: Camera, srcs: list[tuple[F32, Camera]], near: float, far: float,
                config: Config) -> tuple[F32, F32]:
    """Plane-sweep stereo of one reference view → ((h, w) depth (0 = none), (h, w) best score).

    `ref_img` is grey in [0, 1]; source images are grey shifted to [1, 2] (ZNCC ignores the offset and
    the warp's zero border then marks pixels that fall outside the source view).
    """
    h, w = ref_img.shape
    win = (config.window, config.window)
    box = lambda a: cv2.boxFilter(a, cv2.CV_32F, win, borderType=cv2.BORDER_REFLECT)  # noqa: E731
    mI = box(ref_img)
    varI = np.maximum(box(ref_img * ref_img) - mI * mI, 0)
    textured = varI >= config.min_texture**2
    if config.texture_margin > 0:
        # a window only partly textured matches at the depth of its textured part: a blank wall beside a
        # pole inherits the pole's depth, with no discontinuity to reveal it (the wall has no depth);
        # so pixels within `texture_margin` of a textureless window are dropped too
        r = config.texture_margin
        blank = (~textured).astype(np.uint8)
        textured &= cv2.dilate(blank, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) == 0
    inv = np.linspace(1.0 / near, 1.0 / far, config.num_planes)
    # running winner-take-all (no cost volume): best score, its plane, and the scores of the planes
    # either side of it for the parabola refinement
    score = np.full((h, w), -np.inf, np.float32)
    best = np.zeros((h, w), np.int32)
    s0 = np.full((h, w), -1.0, np.float32)
    s2 = np.full((h, w), -1.0, np.float32)
    prev = np.full((h, w), -1.0, np.float32)
    k = min(config.best_k, len(srcs))
    costs = np.empty((len(srcs), h, w), np.float32)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for p, invd in enumerate(inv):
        for s, (img, cam) in enumerate(srcs):
            H = plane_homography(ref, cam, 1.0 / invd)
            # grey levels are shifted to [1, 2] so that the zero border marks pixels outside the view
            J = cv2.warpPerspective(img, H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT,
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
    interior = (best > 0) & (best < config.num_planes - 1)
    denom = s0 - 2 * score + s2
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where(denom < -1e-6, 0.5 * (s0 - s2) / denom, 0.0)
    offset = np.clip(np.nan_to_num(offset), -0.5, 0.5)
    step = inv[1] - inv[0] if len(inv) > 1 else 0.0
    inv_depth = inv[best] + offset * step
    keep = interior & textured & (score >= config.min_zncc) & (inv_depth > 0)
    depth = np.where(keep, 1.0 / np.where(inv_depth > 0, inv_depth, 1.0), 0.0).astype(np.float32)
    return depth, score.astype(np.float32)


def drop_discontinuities(depth: F32, tol: float, radius: int) -> F32:
    """Zero the pixels within `radius` of a depth jump > `tol` (relative) between 4-neighbours."""
    if tol <= 0 or radius <= 0:
        return depth
    with np.errstate(divide="ignore"):
        logd = np.where(depth > 0, np.log(np.maximum(depth, 1e-30)), np.nan)
    jump = np.zeros(depth.shape, bool)
    lim = math.log1p(tol)
    for a, b in ((logd[:, 1:], logd[:, :-1]), (logd[1:, :], logd[:-1, :])):
        with np.errstate(invalid="ignore"):
            j = np.abs(a - b) > lim  # NaN (a side without depth) compares False
        if a.shape[1] != depth.shape[1]:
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
    depth, score = plane_sweep(_gray(ingest.images[i], size), cam, srcs, rng[0], rng[1], config)
    depth = drop_discontinuities(depth, config.discontinuity_tol, config.discontinuity_radius)
    log.info("densify: %s raw %d px (%d neighbours, depth %.3g–%.3g)", ingest.names[i],
             int((depth > 0).sum()), len(neighbors), rng[0], rng[1])
    return SweepResult(depth=depth, score=score, camera=cam, neighbors=neighbors)


# --- geometric consistency ----------------------------------------------------------------------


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
        hj, wj = other.depth.shape
        ok = np.isfinite(uv).all(1) & (z > 0)
        u = np.rint(np.nan_to_num(uv[:, 0], nan=-1)).astype(np.int64)
        v = np.rint(np.nan_to_num(uv[:, 1], nan=-1)).astype(np.int64)
        ok &= (u >= 0) & (u < wj) & (v >= 0) & (v < hj)
        dj = np.zeros(len(ys), np.float32)
        dj[ok] = other.depth[v[ok], u[ok]]
        agree = ok & (dj > 0) & (np.abs(z - dj) <= tol * np.maximum(dj, 1e-12))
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
                 merge=merge_depths, count=_count, version="1")
