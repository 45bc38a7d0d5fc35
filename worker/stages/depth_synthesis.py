"""depth_synthesis: plausible depth samples for superpixels the reconstruction missed (thesis §4.3).

Per image:
1. *targets* are superpixels whose reconstructed samples cover fewer than `target_fraction` of their
   pixels (distinct pixels / area); superpixels the sky stage labelled sky get far depth instead and
   are not targets;
2. each superpixel gets a Lab-histogram descriptor (worker.descriptors); the `candidates` superpixels
   with depth most similar to a target (χ²) are its candidates;
3. on the superpixel adjacency graph with edge length = χ² of the two descriptors, the `sources`
   candidates with the least path cost from the target (Dijkstra) are its sources;
4. the depth histogram of the sources' samples (log-depth bins `depth_bin_width` wide) is accepted when
   its significant bins (≥ `peak_min_fraction` of the highest bin) form one contiguous run — one peak,
   or two peaks that touch; otherwise the target waits for the next iteration, in which the targets
   filled so far are sources too; when an iteration fills nothing the rest are holes;
5. an accepted target gets `samples_per_target` samples at random pixels (seeded), with inverse depth
   Σ P(d_y)‖x−y‖⁻² d_y⁻¹ / Σ P(d_y)‖x−y‖⁻² over the sources' samples y, P = the normalised histogram
   value of y's bin.

Every iteration tests the pending targets against the sources as they were when it began, so the
result does not depend on the order of the targets. `naive_fill` is the comparison baseline.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from worker.artifacts import (
    SOURCE_SKY,
    SOURCE_SYNTH,
    SP_FILLED,
    SP_HOLE,
    SP_SKY,
    SP_TARGET,
    SP_UNUSABLE,
    Calibration,
    DepthSamples,
    ImageSamples,
    ImageSuperpixels,
    ImageSynthesis,
    Ingested,
    SkyResult,
    Superpixels,
    Synthesis,
)
from worker.descriptors import chi2_matrix, chi2_pairs, lab_histograms
from worker.grouping import group_median
from worker.pipeline import Stage
from worker.surround_plane import adjacency_lists, plane_depths

log = logging.getLogger(__name__)

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass
class Config:
    target_fraction: float = 0.005
    """A superpixel is a target when its reconstructed samples cover fewer than this fraction of its
    pixels (distinct pixels holding a sample / area)."""
    histogram_bins: int = 12
    """Bins per Lab channel of the colour descriptor (3× this many values per superpixel); 12 measured
    best of 4/8/12/16/32 on the synthetic street (docs/method.md)."""
    candidates: int = 40
    """How many most-similar (χ²) superpixels with depth a target considers."""
    sources: int = 3
    """How many candidates with the least path cost on the adjacency graph give the depth."""
    samples_per_target: int = 12
    """Synthesized samples added at random pixels of each filled target (fewer if it is smaller)."""
    depth_bin_width: float = 0.05
    """Width of the depth-histogram bins in natural-log depth (0.05 ≈ 5 % of the depth)."""
    peak_min_fraction: float = 0.1
    """A depth-histogram bin is significant when it holds at least this fraction of the highest bin."""
    max_iterations: int = 50
    """Upper bound on fill iterations (it stops earlier as soon as an iteration fills nothing)."""
    path_limit: float = 1.0
    """Dijkstra stops at this path cost (χ² units; χ² of a descriptor pair is in [0, 1], 1 = no colour
    in common): candidates farther than one complete colour change are not sources. 0 = no limit."""
    min_pixel_distance: float = 0.5
    """‖x−y‖ is clamped below at this many pixels in the interpolation weights (a sample on the pixel)."""
    seed: int = 0
    """Seed of the random pixel choice (the image index is mixed in): builds are deterministic."""
    plane_tolerance: float = 0.02
    """A filled target whose reconstructed neighbours surround it and share one plane within this
    relative inverse-depth error takes its depth from that plane (worker.surround_plane); 0 = off
    (the thesis's interpolation only)."""
    plane_min_neighbors: int = 3
    """Reconstructed superpixels needed around a target for the plane test."""
    plane_rings: int = 4
    """Adjacency steps from the target within which those superpixels are looked for."""
    plane_min_on_plane: float = 0.9
    """Share of those superpixels that must lie on the plane (fewer: another surface is near)."""


# --- small vectorised helpers --------------------------------------------------------------------


def _csr(groups: IntArray, count: int) -> tuple[IntArray, IntArray]:
    """Order and (count+1,) offsets grouping items by `groups` (stable)."""
    order = np.argsort(groups, kind="stable")
    offsets = np.zeros(count + 1, dtype=np.int64)
    np.cumsum(np.bincount(groups, minlength=count), out=offsets[1:])
    return order, offsets


def random_pixels(pixels: IntArray, offsets: IntArray, group: int, n: int, rng: np.random.Generator,
                  allowed: NDArray[np.bool_] | None = None) -> IntArray:
    """Up to `n` distinct random pixels of one superpixel, from its run `pixels[offsets[g]:offsets[g+1]]`
    of the pixel list grouped by superpixel, optionally only where `allowed` (flat (H·W,) mask)."""
    members = pixels[offsets[group]:offsets[group + 1]]
    if allowed is not None:
        members = members[allowed[members]]
    if members.size <= n:
        return members
    return members[rng.choice(members.size, size=n, replace=False)]


def sample_pixels(samples: ImageSamples, shape: tuple[int, int]) -> tuple[IntArray, NDArray[np.bool_]]:
    """Linear pixel index of each sample (rounded to the nearest pixel centre) and whether it is usable
    (inside the image, finite positive depth)."""
    h, w = shape
    xy = np.asarray(samples.xy, dtype=np.float64).reshape(-1, 2)
    depth = np.asarray(samples.depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        px = np.rint(xy[:, 0])
        py = np.rint(xy[:, 1])
        ok = np.isfinite(px) & np.isfinite(py) & np.isfinite(depth) & (depth > 0)
        ok &= (px >= 0) & (px < w) & (py >= 0) & (py < h)
    pix = np.where(ok, np.nan_to_num(py) * w + np.nan_to_num(px), 0).astype(np.int64)
    return pix, ok


def target_mask(labels: NDArray[np.int32], samples: ImageSamples, fraction: float,
                count: int | None = None) -> NDArray[np.bool_]:
    """(S,) True for superpixels whose samples cover fewer than `fraction` of their pixels."""
    n = int(labels.max()) + 1 if count is None else count
    pix, ok = sample_pixels(samples, labels.shape)
    covered = np.unique(pix[ok])
    distinct = np.bincount(labels.reshape(-1)[covered], minlength=n)
    area = np.bincount(labels.reshape(-1), minlength=n)
    return (distinct < fraction * area) & (area > 0)


def depth_histogram_test(depth: FloatArray, bin_width: float,
                         min_fraction: float) -> tuple[bool, FloatArray]:
    """Peak test of a set of depths (metres, > 0) and P per depth.

    Bins are `bin_width` wide in log depth, starting at the smallest depth. Significant bins hold at
    least `min_fraction` of the highest bin's count; a *peak* is a maximal run of consecutive
    significant bins. Accepted iff there is exactly one peak (which covers a single peak and two
    contiguous peaks). P of a depth = its bin's count / number of depths (the normalised histogram).
    """
    if depth.size == 0:
        return False, depth
    ld = np.log(depth)
    b = np.floor((ld - ld.min()) / bin_width).astype(np.int64)
    counts = np.bincount(b)
    sig = np.flatnonzero(counts >= min_fraction * counts.max())
    ok = bool(sig[-1] - sig[0] + 1 == sig.size)
    return ok, counts[b] / depth.size


def interpolate_inverse_depth(x: FloatArray, y: FloatArray, depth: FloatArray, p: FloatArray,
                              min_distance: float) -> FloatArray:
    """Depth at pixels x (n, 2) from samples at y (m, 2) with depths (m,) and weights P (m,):
    1/D[x] = Σ P ‖x−y‖⁻² / D[y] / Σ P ‖x−y‖⁻², distances clamped at `min_distance` px."""
    d2 = ((x[:, None, :] - y[None, :, :]) ** 2).sum(axis=-1)
    w = p[None, :] / np.maximum(d2, min_distance * min_distance)
    inv = (w @ (1.0 / depth)) / np.maximum(w.sum(axis=1), 1e-300)
    return 1.0 / inv


# --- the algorithm -------------------------------------------------------------------------------


@dataclass
class _Sources:
    """Depth samples usable as sources, grouped by superpixel (rebuilt after each iteration)."""

    xy: FloatArray
    depth: FloatArray
    sp: IntArray

    def grouped(self, count: int) -> tuple[FloatArray, FloatArray, IntArray]:
        order, offsets = _csr(self.sp, count)
        return self.xy[order], self.depth[order], offsets


@dataclass
class _Pixels:
    """An image's linear pixel ids (y·width + x) grouped by superpixel: `s` owns
    ids[offsets[s]:offsets[s+1]]."""

    ids: IntArray
    offsets: IntArray
    width: int

    def of(self, s: int) -> IntArray:
        """The pixel ids of superpixel `s`."""
        return self.ids[self.offsets[s]:self.offsets[s + 1]]

    def random(self, s: int, n: int, rng: np.random.Generator,
               allowed: NDArray[np.bool_] | None = None) -> IntArray:
        """Up to `n` distinct random pixel ids of superpixel `s` (see random_pixels)."""
        return random_pixels(self.ids, self.offsets, s, n, rng, allowed)

    def xy(self, ids: IntArray) -> FloatArray:
        """(k, 2) pixel-centre positions (x, y) of linear pixel ids."""
        return np.stack([ids % self.width, ids // self.width], axis=1).astype(np.float64)


def synthesize_image(image: NDArray[np.uint8], sp: ImageSuperpixels, samples: ImageSamples,
                     config: Config, sky_mask: NDArray[np.bool_] | None = None,
                     sky_depth: float = float("nan"), seed: int | tuple[int, ...] = 0,
                     ) -> tuple[ImageSynthesis, dict[str, float]]:
    """Depth synthesis for one image → (ImageSynthesis, stats). See the module docstring."""
    t0 = time.perf_counter()
    labels = sp.labels
    h, w = labels.shape
    n = sp.count
    rng = np.random.default_rng(seed)
    flat_labels = labels.reshape(-1).astype(np.int64)
    area = np.bincount(flat_labels, minlength=n)
    pix, ok = sample_pixels(samples, (h, w))
    sample_sp = np.where(ok, flat_labels[pix], -1)

    pixels = _Pixels(*_csr(flat_labels, n), width=w)
    flags = np.zeros(n, dtype=np.uint8)
    target = target_mask(labels, samples, config.target_fraction, n)
    is_sky, sky_xy, sky_d, sky_sp = _sky_samples(sky_mask, sky_depth, target, area, flat_labels, pixels,
                                                 config, rng)
    flags[is_sky] |= SP_SKY
    target &= ~is_sky
    flags[target] |= SP_TARGET

    # Source samples: reconstructed samples of non-targets, plus sky samples.
    src_ok = ok & (sample_sp >= 0)
    src_ok[src_ok] &= ~target[sample_sp[src_ok]]
    xy_all = np.asarray(samples.xy, dtype=np.float64).reshape(-1, 2)
    depth_all = np.asarray(samples.depth, dtype=np.float64)
    sources = _Sources(
        xy=np.concatenate([xy_all[src_ok], sky_xy]),
        depth=np.concatenate([depth_all[src_ok], sky_d]),
        sp=np.concatenate([sample_sp[src_ok], sky_sp]),
    )
    targets = np.flatnonzero(target)
    filled, synth_xy, synth_d, synth_sp, iterations = _fill_targets(image, sp, targets, sources, pixels,
                                                                    config, rng)
    n_plane = 0
    if config.plane_tolerance > 0 and synth_d:
        synth_d, n_plane = _plane_refined_depths(synth_xy, synth_sp, synth_d, xy_all[src_ok],
                                                 depth_all[src_ok], sample_sp[src_ok], sp, pixels, config)

    hole = target & ~filled
    flags[filled] |= SP_FILLED
    flags[hole] |= SP_HOLE
    out, n_synth = _samples_after_synthesis(samples, xy_all, depth_all, sky_xy, sky_d, synth_xy, synth_d)
    flags[_unusable_superpixels(out, flat_labels, (h, w), area, hole, n)] |= SP_UNUSABLE
    stats = _synthesis_stats(flags, int(targets.size), filled, hole, n_synth, n_plane, iterations, t0)
    return ImageSynthesis(sp_flags=flags, samples=out, sky_mask=sky_mask), stats


def _sky_samples(sky_mask: NDArray[np.bool_] | None, sky_depth: float, target: NDArray[np.bool_],
                 area: IntArray, flat_labels: IntArray, pixels: _Pixels, config: Config,
                 rng: np.random.Generator) -> tuple[NDArray[np.bool_], FloatArray, FloatArray, IntArray]:
    """The targets that are mostly sky, and far-depth samples at random sky pixels of each.

    Returns (is_sky (S,), xy (k, 2), depth (k,) = sky_depth, superpixel (k,)); no sky without a
    non-empty mask and a finite positive sky depth.
    """
    n = len(target)
    if not (sky_mask is not None and sky_mask.any() and math.isfinite(sky_depth) and sky_depth > 0):
        return np.zeros(n, dtype=bool), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
    sky_count = np.bincount(flat_labels[sky_mask.reshape(-1)], minlength=n)
    is_sky = target & (sky_count > 0.5 * area)
    flat_sky = sky_mask.reshape(-1)
    picks = [pixels.random(s, config.samples_per_target, rng, flat_sky)
             for s in np.flatnonzero(is_sky).tolist()]
    picked = np.concatenate(picks) if picks else np.zeros(0, np.int64)
    return is_sky, pixels.xy(picked), np.full(picked.size, sky_depth), flat_labels[picked]


def _target_distances(image: NDArray[np.uint8], sp: ImageSuperpixels, targets: IntArray,
                      config: Config) -> tuple[FloatArray, FloatArray]:
    """(T, S) least path cost from each target on the adjacency graph (edge length = χ² of the two
    superpixels' descriptors, cut at `path_limit`) and (T, S) χ² descriptor distance."""
    n = sp.count
    hist = lab_histograms(image, sp.labels, config.histogram_bins, n)
    adj = np.asarray(sp.adjacency, dtype=np.int64).reshape(-1, 2)
    # +tiny: identical neighbours still count as connected (csgraph drops explicit zeros).
    length = chi2_pairs(hist[adj[:, 0]], hist[adj[:, 1]]) + 1e-12
    graph = coo_matrix((length, (adj[:, 0], adj[:, 1])), shape=(n, n)).tocsr()
    limit = config.path_limit if config.path_limit > 0 else np.inf
    path = dijkstra(graph, directed=False, indices=targets, limit=limit)
    similarity = chi2_matrix(hist[targets], hist)
    return path, similarity


def _fill_targets(image: NDArray[np.uint8], sp: ImageSuperpixels, targets: IntArray, sources: _Sources,
                  pixels: _Pixels, config: Config, rng: np.random.Generator,
                  ) -> tuple[NDArray[np.bool_], list[FloatArray], list[FloatArray], list[IntArray], int]:
    """Steps 2–5 of the module docstring, iterated until an iteration fills nothing.

    Returns (filled (S,), then per filled target in fill order its synthesized xy (k, 2), depths (k,)
    and superpixel (k,), and the number of iterations run).
    """
    n = sp.count
    has_depth = np.bincount(sources.sp, minlength=n) > 0
    filled = np.zeros(n, dtype=bool)
    synth_xy: list[FloatArray] = []
    synth_d: list[FloatArray] = []
    synth_sp: list[IntArray] = []
    iterations = 0
    if not (targets.size and has_depth.any()):
        return filled, synth_xy, synth_d, synth_sp, iterations
    path, similarity = _target_distances(image, sp, targets, config)
    pending = np.ones(targets.size, dtype=bool)
    last_choice = np.full((targets.size, config.sources), -1, dtype=np.int64)
    for iterations in range(1, config.max_iterations + 1):  # noqa: B007 (reported in stats)
        rows = np.flatnonzero(pending)
        choice = _choose_sources(similarity[rows], path[rows], has_depth, config)
        changed = (choice != last_choice[rows]).any(axis=1) & (choice >= 0).any(axis=1)
        last_choice[rows] = choice
        new_xy, new_d, new_sp, accepted = _fill_round(rows[changed], choice[changed], targets, sources,
                                                      pixels, n, config, rng)
        pending[accepted] = False
        filled[targets[accepted]] = True
        if not new_d:
            break
        synth_xy.extend(new_xy)
        synth_d.extend(new_d)
        synth_sp.extend(new_sp)
        sources = _Sources(np.concatenate([sources.xy, *new_xy]), np.concatenate([sources.depth, *new_d]),
                           np.concatenate([sources.sp, *new_sp]))
        has_depth[np.concatenate(new_sp)] = True
        if not pending.any():
            break
    return filled, synth_xy, synth_d, synth_sp, iterations


def _fill_round(rows: IntArray, choices: IntArray, targets: IntArray, sources: _Sources, pixels: _Pixels,
                n: int, config: Config, rng: np.random.Generator,
                ) -> tuple[list[FloatArray], list[FloatArray], list[IntArray], IntArray]:
    """Test target rows `rows` against their chosen source superpixels (`choices`, −1 = none) as the
    sources are at the start of the round; the accepted get samples with interpolated depth.

    Returns the new samples' xy, depths and superpixel per accepted target, and the accepted rows.
    """
    s_xy, s_d, s_off = sources.grouped(n)
    new_xy: list[FloatArray] = []
    new_d: list[FloatArray] = []
    new_sp: list[IntArray] = []
    accepted: list[int] = []
    for r, ch in zip(rows, choices, strict=True):
        idx = np.concatenate([np.arange(s_off[c], s_off[c + 1]) for c in ch if c >= 0])
        peaked, p = depth_histogram_test(s_d[idx], config.depth_bin_width, config.peak_min_fraction)
        if not peaked:
            continue
        t = targets[r]
        px = pixels.random(t, config.samples_per_target, rng)
        x = pixels.xy(px)
        d = interpolate_inverse_depth(x, s_xy[idx], s_d[idx], p, config.min_pixel_distance)
        new_xy.append(x)
        new_d.append(d)
        new_sp.append(np.full(px.size, t, dtype=np.int64))
        accepted.append(int(r))
    return new_xy, new_d, new_sp, np.array(accepted, dtype=np.int64)


def _plane_refined_depths(synth_xy: list[FloatArray], synth_sp: list[IntArray], synth_d: list[FloatArray],
                          rec_xy: FloatArray, rec_d: FloatArray, rec_sp: IntArray, sp: ImageSuperpixels,
                          pixels: _Pixels, config: Config) -> tuple[list[FloatArray], int]:
    """`synth_d` with the depths of each filled target that reconstructed neighbours on one plane
    surround taken from that plane (worker.surround_plane), and how many targets that was.

    Only reconstructed samples (rec_*: xy, depth, superpixel) fit the planes, after all iterations: a
    synthesized or refined depth never feeds another target's plane.
    """
    n = sp.count
    depths = list(synth_d)
    n_plane = 0
    order, rec_off = _csr(rec_sp, n)
    rec_xy, rec_d = rec_xy[order], rec_d[order]
    neighbors = adjacency_lists(np.asarray(sp.adjacency, dtype=np.int64).reshape(-1, 2), n)
    w = pixels.width
    for k, (x, t_sp) in enumerate(zip(synth_xy, synth_sp, strict=True)):
        t = int(t_sp[0])
        members = pixels.of(t)
        center = np.array([np.mean(members % w), np.mean(members // w)], np.float64)
        z = plane_depths(t, x, center, neighbors, rec_xy, rec_d, rec_off, config.plane_tolerance,
                         config.plane_min_neighbors, config.plane_rings, config.plane_min_on_plane)
        if z is not None:
            depths[k] = z
            n_plane += 1
    return depths, n_plane


def _samples_after_synthesis(samples: ImageSamples, xy_all: FloatArray, depth_all: FloatArray,
                             sky_xy: FloatArray, sky_d: FloatArray, synth_xy: list[FloatArray],
                             synth_d: list[FloatArray]) -> tuple[ImageSamples, int]:
    """The image's samples, then the sky samples, then the synthesized ones; and how many of the
    latter there are."""
    out_xy = np.concatenate([xy_all, sky_xy, *synth_xy])
    out_d = np.concatenate([depth_all, sky_d, *synth_d])
    n_synth = out_d.size - len(samples.depth) - sky_d.size
    out = ImageSamples(
        xy=out_xy.astype(np.float32),
        depth=out_d.astype(np.float32),
        source=np.concatenate([np.asarray(samples.source, dtype=np.uint8),
                               np.full(sky_d.size, SOURCE_SKY, np.uint8),
                               np.full(n_synth, SOURCE_SYNTH, np.uint8)]),
        point_id=np.concatenate([np.asarray(samples.point_id, dtype=np.int64),
                                 np.full(sky_d.size + n_synth, -1, np.int64)]),
    )
    return out, n_synth


def _unusable_superpixels(out: ImageSamples, flat_labels: IntArray, shape: tuple[int, int], area: IntArray,
                          hole: NDArray[np.bool_], n: int) -> NDArray[np.bool_]:
    """(S,) superpixels never to be drawn: no sample at all after synthesis, no pixel, or a hole (its
    depth is not trusted)."""
    out_pix, out_ok = sample_pixels(out, shape)
    with_sample = np.bincount(flat_labels[out_pix[out_ok]], minlength=n) > 0
    return ~with_sample | hole | (area == 0)


def _synthesis_stats(flags: NDArray[np.uint8], n_targets: int, filled: NDArray[np.bool_],
                     hole: NDArray[np.bool_], n_synth: int, n_plane: int, iterations: int,
                     t0: float) -> dict[str, float]:
    """The per-image numbers `_merge` totals (time_s: seconds since `t0`)."""
    return {
        "superpixels": float(len(flags)),
        "targets": float(n_targets),
        "filled": float(filled.sum()),
        "holes": float(hole.sum()),
        "sky_superpixels": float((flags & SP_SKY > 0).sum()),
        "unusable": float((flags & SP_UNUSABLE > 0).sum()),
        "synthesized_samples": float(n_synth),
        "plane_filled": float(n_plane),
        "iterations": float(iterations),
        "filled_fraction": float(filled.sum() / n_targets) if n_targets else 1.0,
        "time_s": time.perf_counter() - t0,
    }


def _choose_sources(similarity: FloatArray, path: FloatArray, has_depth: NDArray[np.bool_],
                    config: Config) -> IntArray:
    """(R, sources) source superpixels per target row: among the `candidates` most similar superpixels
    with depth, those with the least path cost; −1 where fewer reachable candidates exist."""
    r, n = similarity.shape
    out = np.full((r, config.sources), -1, dtype=np.int64)
    n_depth = int(has_depth.sum())
    if r == 0 or n_depth == 0:
        return out
    sim = np.where(has_depth[None, :], similarity, np.inf)
    k = min(config.candidates, n_depth)
    cand = np.argpartition(sim, k - 1, axis=1)[:, :k] if k < n else np.argsort(sim, axis=1)[:, :k]
    cost = np.take_along_axis(path, cand, axis=1)
    cost = np.where(np.isfinite(np.take_along_axis(sim, cand, axis=1)), cost, np.inf)
    m = min(config.sources, k)
    best = np.argsort(cost, axis=1, kind="stable")[:, :m]
    chosen = np.take_along_axis(cand, best, axis=1)
    reachable = np.isfinite(np.take_along_axis(cost, best, axis=1))
    out[:, :m] = np.where(reachable, chosen, -1)
    return out


def naive_fill(sp: ImageSuperpixels, samples: ImageSamples, target_fraction: float = 0.005,
               max_rounds: int = 1000) -> FloatArray:
    """Comparison baseline: each target takes the median of the median depths of its adjacent
    superpixels with depth; rounds repeat so targets with only target neighbours take from targets
    filled in the round before. → (S,) depth per superpixel (median of its own samples for
    non-targets), NaN where nothing reached."""
    n = sp.count
    labels = sp.labels
    target = target_mask(labels, samples, target_fraction, n)
    pix, ok = sample_pixels(samples, labels.shape)
    s_sp = labels.reshape(-1)[pix[ok]].astype(np.int64)
    s_d = np.asarray(samples.depth, dtype=np.float64)[ok]
    keep = ~target[s_sp]
    depth = group_median(s_sp[keep], s_d[keep], n)
    adj = np.asarray(sp.adjacency, dtype=np.int64).reshape(-1, 2)
    both = np.concatenate([adj, adj[:, ::-1]])  # (a, b): a may take from b
    for _ in range(max_rounds):
        todo = target & np.isnan(depth)
        use = todo[both[:, 0]] & ~np.isnan(depth[both[:, 1]])
        if not use.any():
            break
        new = group_median(both[use, 0], depth[both[use, 1]], n)
        depth = np.where(todo & ~np.isnan(new), new, depth)
    return depth


# --- stage ---------------------------------------------------------------------------------------


def _count(ingest: Ingested, **_: Any) -> int:
    return len(ingest.images)


def _per_image(config: Config, i: int, ingest: Ingested, calibrate: Calibration, depth_samples: DepthSamples,
               superpixels: Superpixels, sky: SkyResult) -> tuple[ImageSynthesis, dict[str, float]]:
    sky_mask = sky.masks[i] if sky.ran[i] else None
    result, stats = synthesize_image(ingest.images[i], superpixels.images[i], depth_samples.images[i], config,
                                     sky_mask=sky_mask, sky_depth=sky.sky_depth[i], seed=(config.seed, i))
    if calibrate.cameras[i] is None:
        log.info("image %s: unregistered, nothing to synthesize from", ingest.names[i])
    log.info("depth synthesis %s: %d/%d targets filled, %d holes, %.2f s", ingest.names[i],
             stats["filled"], stats["targets"], stats["holes"], stats["time_s"])
    return result, stats


def _merge(config: Config, parts: list[tuple[ImageSynthesis, dict[str, float]]], **_: Any) -> Synthesis:
    images = [p[0] for p in parts]
    per = [p[1] for p in parts]
    totals = {k: float(sum(s[k] for s in per)) for k in ("targets", "filled", "holes", "sky_superpixels",
                                                         "unusable", "synthesized_samples",
                                                         "plane_filled")}
    totals["filled_fraction"] = totals["filled"] / totals["targets"] if totals["targets"] else 1.0
    times = [s["time_s"] for s in per]
    totals["time_per_image_median_s"] = float(np.median(times)) if times else 0.0
    totals["time_per_image_max_s"] = float(max(times)) if times else 0.0
    totals["time_total_s"] = float(sum(times))
    totals["iterations_max"] = float(max((s["iterations"] for s in per), default=0.0))
    return Synthesis(images=images, stats=totals)


def stage(config: Config) -> Stage:
    return Stage(name="depth_synthesis", config=config,
                 deps=("ingest", "calibrate", "depth_samples", "superpixels", "sky"),
                 per_image=_per_image, merge=_merge, count=_count, version="3")
