"""sky: find sky pixels by a graph cut, so depth synthesis can give them a far depth (thesis appendix B).

Runs on an image only when some *depthless* superpixel (reconstructed samples cover fewer than
`depthless_fraction` of its pixels) touches the top border over at least `min_top_border_fraction`
of the border's width; otherwise it records why not. When it runs, a two-label graph cut over the
pixels (PyMaxflow: the maintained Boykov–Kolmogorov max-flow, with a grid API) decides sky / not sky:

- data term: top-border pixels of depthless superpixels are forced sky; pixels of superpixels with
  depth, and pixels holding a sample, are forced non-sky; the other pixels of depthless superpixels
  pay `color_weight`·(−log p(colour | label)) with joint Lab histogram colour models, sky learnt from
  the depthless superpixels touching the top border, non-sky from the superpixels with depth;
- smoothness between 4-neighbours: `smooth_inside` inside a superpixel (dear), `smooth_across`
  across a superpixel boundary (cheap), so the cut follows superpixel boundaries.

Sky components not connected to the top border are dropped (sky is above, images are upright).
Then every remaining component must be *at infinity*: warped by the rotation-only homography
H∞ = K_j R_j R_iᵀ K_i⁻¹ into the `consistency_views` registered views nearest to this one, its pixels
must keep their colour (RGB distance ≤ `consistency_rgb` in at least one view, after matching the
neighbour's exposure by a per-channel gain) — at most
`max_inconsistent` of the pixels seen by a neighbour may change, and no fronto-parallel plane at a
typical scene depth (`plane_percentiles`) may explain it better by more than `infinity_margin`.
Blank walls and depthless textures touching the top border (which the cut alone would call sky) move
with parallax, or fit their own depth better than infinity, and fail; sky does not move. Without
registered neighbours this check is skipped (and the reason says so).

Once some sky is confirmed, a second cut is seeded by it alone (its colours are the sky model; the
other top-border pixels are not forced), may also take the sample-free pixels of superpixels with
depth that touch the confirmed sky (SLIC superpixels straddling a skyline), with contrast-sensitive
smoothness inside superpixels; its components pass the same check with `max_inconsistent_second`.

The sky depth is the `depth_percentile` percentile of the image's sample depths × `depth_factor`. The cut
runs at `work_width` pixels wide at most (the mask is scaled back up, nearest neighbour).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any

import cv2
import maxflow
import numpy as np
from numpy.typing import NDArray

from proto.cameras import Camera
from worker.artifacts import (
    Calibration,
    DepthSamples,
    ImageSamples,
    ImageSuperpixels,
    Ingested,
    SkyResult,
    Superpixels,
)
from worker.pipeline import Stage
from worker.stages.depth_synthesis import sample_pixels, target_mask

log = logging.getLogger(__name__)

FORCED = 1e6
"""Cost of a forbidden label (the thesis's 10⁶)."""


@dataclass
class Config:
    depthless_fraction: float = 0.005
    """A superpixel is depthless when its samples cover fewer than this fraction of its pixels (the
    depth-synthesis target threshold)."""
    min_top_border_fraction: float = 0.05
    """Run only when depthless superpixels cover at least this fraction of the top border's width."""
    color_bins: int = 8
    """Bins per Lab channel of the joint colour histograms of the data term."""
    color_weight: float = 1.0
    """Weight of the colour data term per pixel (units of −log probability)."""
    smooth_inside: float = 50.0
    """Cost of a label change between 4-neighbours inside one superpixel."""
    smooth_across: float = 1.0
    """Cost of a label change between 4-neighbours across a superpixel boundary."""
    work_width: int = 384
    """The cut runs at most this many pixels wide (the image is scaled down, keeping its aspect)."""
    depth_percentile: float = 95.0
    """Sky depth: this percentile of the image's sample depths…"""
    depth_factor: float = 1.0
    """…times this factor."""
    consistency_views: int = 2
    """Neighbouring views (nearest camera centres) in which sky must stay put (0 = no check)."""
    consistency_rgb: float = 20.0
    """Colour change (RGB distance, 8-bit units, after matching exposure) up to which a pixel counts
    as unmoved."""
    max_inconsistent: float = 0.35
    """A sky component is kept when at most this fraction of its checkable pixels moved…"""
    min_seen: float = 0.2
    """…and the neighbours see at least this fraction of it (else it cannot be shown to be sky)."""
    min_component: float = 0.001
    """Sky components smaller than this fraction of the image are dropped."""
    plane_percentiles: tuple[float, ...] = (50.0, 95.0)
    """Finite-depth alternatives: fronto-parallel planes at these percentiles of the sample depths."""
    second_pass: bool = True
    max_inconsistent_second: float = 0.5
    """`max_inconsistent` for the second pass (the image is known to show sky by then)."""
    mixed_superpixels: bool = True
    """Second pass: superpixels with depth touching the confirmed sky may be partly sky (pixels more
    than a pixel from any sample), with contrast-sensitive smoothness inside superpixels."""
    edge_sigma: float = 10.0
    """Second pass: colour difference (Lab units) scale of the contrast-sensitive smoothness."""
    """When the check rejects part of the candidate, cut again seeded by the confirmed sky only."""
    infinity_margin: float = 0.15
    """Sky must move at most this much more (fraction of pixels) under H∞ than under any finite plane."""


@dataclass
class ImageSky:
    ran: bool
    reason: str
    mask: NDArray[np.bool_] | None
    sky_depth: float
    time_s: float = 0.0


def _joint_color_bins(image: NDArray[np.uint8], bins: int) -> NDArray[np.int64]:
    lab = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2LAB).astype(np.int64)
    q = (lab * bins) >> 8
    out: NDArray[np.int64] = (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]
    return out


def _neg_log_model(cells: NDArray[np.int64], size: int) -> NDArray[np.float64]:
    """−log p per colour cell from the cells of the model's pixels (add-one smoothing)."""
    counts = np.bincount(cells, minlength=size).astype(np.float64) + 1.0
    out: NDArray[np.float64] = -np.log(counts / counts.sum())
    return out


def sky_cut(image: NDArray[np.uint8], labels: NDArray[np.int32], depthless: NDArray[np.bool_],
            sample_mask: NDArray[np.bool_], config: Config,
            known_sky: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """(H, W) sky mask by graph cut (see the module docstring), at the image's resolution.

    `depthless` is (S,) per superpixel, `sample_mask` (H, W) marks pixels holding a depth sample.
    With `known_sky` ((H, W), sky already confirmed), only its top-row pixels are seeds and the sky
    colour model is learnt from it (the second pass, after the at-infinity check).
    """
    h, w = labels.shape
    scale = min(1.0, config.work_width / max(w, 1))
    img: NDArray[np.uint8]
    if scale < 1.0:
        dsize = (max(1, round(w * scale)), max(1, round(h * scale)))
        img = np.asarray(cv2.resize(image, dsize, interpolation=cv2.INTER_AREA), dtype=np.uint8)
        lab_s = cv2.resize(labels, dsize, interpolation=cv2.INTER_NEAREST)
        smp = cv2.resize(sample_mask.astype(np.uint8), dsize, interpolation=cv2.INTER_AREA) > 0
        known = (None if known_sky is None else
                 cv2.resize(known_sky.astype(np.uint8), dsize, interpolation=cv2.INTER_NEAREST) > 0)
    else:
        img, lab_s, smp, known = image, labels, sample_mask, known_sky
    allowed_sp = depthless.copy()
    if known is not None and config.mixed_superpixels:
        # Superpixels with depth that touch the confirmed sky may straddle the skyline (samples on
        # the building side only): their pixels away from every sample may be sky too.
        ring = cv2.dilate(known.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        allowed_sp[np.unique(lab_s[ring])] = True
        smp = cv2.dilate(smp.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    free = allowed_sp[lab_s] & ~smp
    seeds = np.zeros_like(free)
    seeds[0] = free[0]
    if known is not None:
        seeds[0] &= known[0]
        in_top = known & free
    else:
        in_top = np.isin(lab_s, np.unique(lab_s[0][depthless[lab_s[0]]]))

    cells = _joint_color_bins(img, config.color_bins)
    n_cells = config.color_bins ** 3
    cost_sky = _neg_log_model(cells[in_top], n_cells)[cells] * config.color_weight
    cost_non = _neg_log_model(cells[~depthless[lab_s]], n_cells)[cells] * config.color_weight
    cost_sky = np.where(free, cost_sky, FORCED)
    cost_non = np.where(seeds, FORCED, np.where(free, cost_non, 0.0))
    cost_sky[seeds] = 0.0

    g = maxflow.Graph[float]()
    nodes = g.add_grid_nodes(lab_s.shape)
    inside_r = np.full(lab_s.shape[0:1] + (lab_s.shape[1] - 1,), config.smooth_inside)
    inside_d = np.full((lab_s.shape[0] - 1, lab_s.shape[1]), config.smooth_inside)
    if known is not None and config.mixed_superpixels:
        # Contrast-sensitive inside superpixels: a strong colour edge (the skyline) is cheap to cut.
        lab_img = cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float32)
        two_s2 = 2.0 * config.edge_sigma ** 2
        inside_r = inside_r * np.exp(-((lab_img[:, 1:] - lab_img[:, :-1]) ** 2).sum(-1) / two_s2)
        inside_d = inside_d * np.exp(-((lab_img[1:] - lab_img[:-1]) ** 2).sum(-1) / two_s2)
    right = np.full(lab_s.shape, config.smooth_inside)
    right[:, :-1] = np.where(lab_s[:, :-1] != lab_s[:, 1:], config.smooth_across, inside_r)
    down = np.full(lab_s.shape, config.smooth_inside)
    down[:-1] = np.where(lab_s[:-1] != lab_s[1:], config.smooth_across, inside_d)
    g.add_grid_edges(nodes, weights=right, structure=np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0]]),
                     symmetric=True)
    g.add_grid_edges(nodes, weights=down, structure=np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]]),
                     symmetric=True)
    # Source = sky: a node left on the source side pays its sink capacity, i.e. the cost of "sky".
    g.add_grid_tedges(nodes, cost_non, cost_sky)
    g.maxflow()
    sky = ~g.get_grid_segments(nodes)

    # Keep sky connected to the top border.
    n_comp, comp = cv2.connectedComponents(sky.astype(np.uint8), connectivity=4)
    if n_comp > 1:
        top = np.unique(comp[0][sky[0]])
        sky = np.isin(comp, top) & sky
    if scale < 1.0:
        sky = cv2.resize(sky.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    out: NDArray[np.bool_] = sky & allowed_sp[labels] & ~sample_mask
    return out


def infinity_warps(image: NDArray[np.uint8], camera: Camera,
                   neighbours: list[tuple[NDArray[np.uint8], Camera]], depth: float = np.inf,
                   ) -> list[tuple[NDArray[np.float32], NDArray[np.bool_]]]:
    """Each neighbour image warped into this view as if everything were at infinity (H∞ = K_j R_j R_iᵀ
    K_i⁻¹), or on the fronto-parallel plane at `depth` (H = K_j (R_rel + t_rel·(0,0,1)/depth) K_i⁻¹),
    as float RGB, with the mask of pixels whose ray lands inside it."""
    h, w = image.shape[:2]
    out = []
    for img_j, cam_j in neighbours:
        R_rel = cam_j.R @ camera.R.T
        M = R_rel.copy()
        if np.isfinite(depth):
            t_rel = cam_j.t - R_rel @ camera.t
            M[:, 2] += t_rel / depth
        H = cam_j.K @ M @ np.linalg.inv(camera.K)
        warped = cv2.warpPerspective(img_j, H, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        inside = cv2.warpPerspective(np.full(img_j.shape[:2], 255, np.uint8), H, (w, h),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) == 255
        out.append((warped.astype(np.float32), inside))
    return out


def component_motion(image: NDArray[np.uint8], comp: NDArray[np.int32], count: int,
                     warps: list[tuple[NDArray[np.float32], NDArray[np.bool_]]], config: Config,
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per connected component 1..count-1 of `comp`: (fraction of its seen pixels that moved, fraction
    of it seen) under one set of neighbour warps.

    Per component and neighbour the neighbour's exposure is matched by a per-channel gain (ratio of
    medians over the component); a pixel *moved* when in every neighbour that sees it the RGB distance
    exceeds `consistency_rgb`.
    """
    moved_frac = np.ones(count)
    seen_frac = np.zeros(count)
    img = image.astype(np.float32)
    flat = comp.reshape(-1)
    order = np.argsort(flat, kind="stable")
    offsets = np.searchsorted(flat[order], np.arange(count + 1))
    for c in range(1, count):
        idx = order[offsets[c]:offsets[c + 1]]
        ys, xs = np.divmod(idx, comp.shape[1])
        best = np.full(idx.size, np.inf, dtype=np.float32)
        seen = np.zeros(idx.size, dtype=bool)
        mine = img[ys, xs]
        for warped, inside in warps:
            ins = inside[ys, xs]
            if ins.sum() < 16:
                continue
            theirs = warped[ys, xs]
            gain = np.median(mine[ins], axis=0) / np.maximum(np.median(theirs[ins], axis=0), 1.0)
            dist = np.sqrt(((mine - theirs * np.clip(gain, 0.5, 2.0)) ** 2).sum(axis=1))
            best = np.where(ins, np.minimum(best, dist), best)
            seen |= ins
        if idx.size:
            seen_frac[c] = seen.mean()
            moved_frac[c] = (seen & (best > config.consistency_rgb)).sum() / max(int(seen.sum()), 1)
    return moved_frac, seen_frac


def reject_moving_components(image: NDArray[np.uint8], mask: NDArray[np.bool_],
                             at_infinity: list[tuple[NDArray[np.float32], NDArray[np.bool_]]],
                             at_depths: list[list[tuple[NDArray[np.float32], NDArray[np.bool_]]]],
                             config: Config) -> tuple[NDArray[np.bool_], float]:
    """Keep the connected components of `mask` that are at infinity → (kept mask, moved fraction of
    the largest candidate component under H∞).

    A component is kept when neighbours see at least `min_seen` of it, at most `max_inconsistent` of
    what they see moved under H∞, and H∞ explains it nearly as well as the best of the finite-depth
    plane warps `at_depths` (moved(∞) ≤ moved(depth) + `infinity_margin`): a uniform wall stays put
    under any warp except at its edges, and fits its own depth better than infinity. Components
    under `min_component` of the image are dropped.
    """
    n, labelled = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    comp = np.asarray(labelled, dtype=np.int32)
    area = np.bincount(comp.reshape(-1), minlength=n)
    moved, seen = component_motion(image, comp, n, at_infinity, config)
    keep = (area >= config.min_component * mask.size) & (seen >= config.min_seen)
    keep &= moved <= config.max_inconsistent
    for warps in at_depths:
        moved_z, _ = component_motion(image, comp, n, warps, config)
        keep &= moved <= moved_z + config.infinity_margin
    keep[0] = False
    largest = int(np.argmax(area[1:])) + 1 if n > 1 else 0
    out: NDArray[np.bool_] = keep[comp] & mask
    return out, float(moved[largest]) if n > 1 else 0.0


def nearest_views(i: int, cameras: list[Camera | None], count: int) -> list[int]:
    """Indices of the `count` registered cameras with centres nearest to camera i (not i)."""
    cam = cameras[i]
    if cam is None or count <= 0:
        return []
    others = [(float(np.linalg.norm(c.center - cam.center)), j) for j, c in enumerate(cameras)
              if c is not None and j != i]
    return [j for _, j in sorted(others)[:count]]


def detect_sky(image: NDArray[np.uint8], sp: ImageSuperpixels, samples: ImageSamples,
               config: Config, camera: Camera | None = None,
               neighbours: list[tuple[NDArray[np.uint8], Camera]] | None = None) -> ImageSky:
    """Decide whether the image needs the sky cut, run it if so, check the candidates are at infinity
    against `neighbours` (images with their cameras; skipped when None or empty), give the sky depth."""
    t0 = time.perf_counter()
    labels = sp.labels
    h, w = labels.shape
    pix, ok = sample_pixels(samples, (h, w))
    depths = np.asarray(samples.depth, dtype=np.float64)[ok]
    if depths.size == 0:
        return ImageSky(False, "the image has no depth samples (unregistered?): no depth to place sky at",
                        None, float("nan"), time.perf_counter() - t0)
    depthless = target_mask(labels, samples, config.depthless_fraction, sp.count)
    top_cover = float(depthless[labels[0]].mean()) if w else 0.0
    if top_cover == 0.0:
        return ImageSky(False, "no depthless superpixel touches the top border", None, float("nan"),
                        time.perf_counter() - t0)
    if top_cover < config.min_top_border_fraction:
        return ImageSky(False, f"depthless superpixels cover only {100 * top_cover:.1f} % of the top border "
                               f"(< {100 * config.min_top_border_fraction:.1f} %)", None, float("nan"),
                        time.perf_counter() - t0)
    sample_mask = np.zeros(h * w, dtype=bool)
    sample_mask[pix[ok]] = True
    mask = sky_cut(image, labels, depthless, sample_mask.reshape(h, w), config)
    sky_depth = float(np.percentile(depths, config.depth_percentile)) * config.depth_factor
    reason = f"depthless superpixels cover {100 * top_cover:.1f} % of the top border"
    if camera is not None and neighbours:
        candidates = float(mask.mean())
        at_depths = [infinity_warps(image, camera, neighbours, depth=float(z))
                     for z in np.percentile(depths, config.plane_percentiles)]
        at_inf = infinity_warps(image, camera, neighbours)
        first = mask
        mask, moved_frac = reject_moving_components(image, first, at_inf, at_depths, config)
        if config.second_pass and mask.any():
            # Part of the candidate was rejected (often sky merged with a blank wall at the top):
            # cut again with the confirmed sky as the only seeds and colour model, check again.
            second = sky_cut(image, labels, depthless, sample_mask.reshape(h, w), config, known_sky=mask)
            relaxed = dataclasses.replace(config, max_inconsistent=config.max_inconsistent_second)
            kept, _ = reject_moving_components(image, second, at_inf, at_depths, relaxed)
            mask = mask | kept
        if not mask.any():
            return ImageSky(False, f"{reason}, but the sky candidate ({100 * candidates:.1f} % of the image) "
                                   f"is not at infinity: {100 * moved_frac:.0f} % of it moves in "
                                   f"neighbouring views, or a finite plane explains it better (blank wall?)",
                            None, float("nan"), time.perf_counter() - t0)
        reason += f"; at infinity in {len(neighbours)} neighbouring views"
    else:
        reason += "; no registered neighbour view to check it is at infinity"
    reason += f"; {100 * mask.mean():.1f} % of the pixels labelled sky"
    return ImageSky(True, reason, mask, sky_depth, time.perf_counter() - t0)


def _count(ingest: Ingested, **_: Any) -> int:
    return len(ingest.images)


def _per_image(config: Config, i: int, ingest: Ingested, calibrate: Calibration, depth_samples: DepthSamples,
               superpixels: Superpixels) -> ImageSky:
    cams = calibrate.cameras
    neighbours = [(ingest.images[j], cams[j]) for j in nearest_views(i, cams, config.consistency_views)]
    result = detect_sky(ingest.images[i], superpixels.images[i], depth_samples.images[i], config,
                        camera=cams[i], neighbours=[(im, c) for im, c in neighbours if c is not None])
    log.info("sky %s: %s (%s, %.2f s)", ingest.names[i], "ran" if result.ran else "skipped", result.reason,
             result.time_s)
    return result


def _merge(config: Config, parts: list[ImageSky], **_: Any) -> SkyResult:
    return SkyResult(ran=[p.ran for p in parts], reason=[p.reason for p in parts],
                     masks=[p.mask for p in parts], sky_depth=[p.sky_depth for p in parts])


def stage(config: Config) -> Stage:
    return Stage(name="sky", config=config, deps=("ingest", "calibrate", "depth_samples", "superpixels"),
                 per_image=_per_image, merge=_merge, count=_count, version="2")
