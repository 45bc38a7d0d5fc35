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

Sky components not connected to the top border are dropped (sky is above, images are upright). The
sky depth is the `depth_percentile` percentile of the image's sample depths × `depth_factor`. The cut
runs at `work_width` pixels wide at most (the mask is scaled back up, nearest neighbour).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import cv2
import maxflow
import numpy as np
from numpy.typing import NDArray

from worker.artifacts import DepthSamples, ImageSamples, ImageSuperpixels, Ingested, SkyResult, Superpixels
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
            sample_mask: NDArray[np.bool_], config: Config) -> NDArray[np.bool_]:
    """(H, W) sky mask by graph cut (see the module docstring), at the image's resolution.

    `depthless` is (S,) per superpixel, `sample_mask` (H, W) marks pixels holding a depth sample.
    """
    h, w = labels.shape
    scale = min(1.0, config.work_width / max(w, 1))
    img: NDArray[np.uint8]
    if scale < 1.0:
        dsize = (max(1, round(w * scale)), max(1, round(h * scale)))
        img = np.asarray(cv2.resize(image, dsize, interpolation=cv2.INTER_AREA), dtype=np.uint8)
        lab_s = cv2.resize(labels, dsize, interpolation=cv2.INTER_NEAREST)
        smp = cv2.resize(sample_mask.astype(np.uint8), dsize, interpolation=cv2.INTER_AREA) > 0
    else:
        img, lab_s, smp = image, labels, sample_mask
    free = depthless[lab_s] & ~smp
    top_sp = np.unique(lab_s[0][depthless[lab_s[0]]])
    seeds = np.zeros_like(free)
    seeds[0] = free[0]

    cells = _joint_color_bins(img, config.color_bins)
    n_cells = config.color_bins ** 3
    in_top = np.isin(lab_s, top_sp)
    cost_sky = _neg_log_model(cells[in_top], n_cells)[cells] * config.color_weight
    cost_non = _neg_log_model(cells[~depthless[lab_s]], n_cells)[cells] * config.color_weight
    cost_sky = np.where(free, cost_sky, FORCED)
    cost_non = np.where(seeds, FORCED, np.where(free, cost_non, 0.0))
    cost_sky[seeds] = 0.0

    g = maxflow.Graph[float]()
    nodes = g.add_grid_nodes(lab_s.shape)
    right = np.full(lab_s.shape, config.smooth_inside)
    right[:, :-1] = np.where(lab_s[:, :-1] != lab_s[:, 1:], config.smooth_across, config.smooth_inside)
    down = np.full(lab_s.shape, config.smooth_inside)
    down[:-1] = np.where(lab_s[:-1] != lab_s[1:], config.smooth_across, config.smooth_inside)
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
    out: NDArray[np.bool_] = sky & depthless[labels] & ~sample_mask
    return out


def detect_sky(image: NDArray[np.uint8], sp: ImageSuperpixels, samples: ImageSamples,
               config: Config) -> ImageSky:
    """Decide whether the image needs the sky cut, run it if so, and give the sky depth."""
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
    reason = (f"depthless superpixels cover {100 * top_cover:.1f} % of the top border; "
              f"{100 * mask.mean():.1f} % of the pixels labelled sky")
    return ImageSky(True, reason, mask, sky_depth, time.perf_counter() - t0)


def _count(ingest: Ingested, **_: Any) -> int:
    return len(ingest.images)


def _per_image(config: Config, i: int, ingest: Ingested, depth_samples: DepthSamples,
               superpixels: Superpixels) -> ImageSky:
    result = detect_sky(ingest.images[i], superpixels.images[i], depth_samples.images[i], config)
    log.info("sky %s: %s (%s, %.2f s)", ingest.names[i], "ran" if result.ran else "skipped", result.reason,
             result.time_s)
    return result


def _merge(config: Config, parts: list[ImageSky], **_: Any) -> SkyResult:
    return SkyResult(ran=[p.ran for p in parts], reason=[p.reason for p in parts],
                     masks=[p.mask for p in parts], sky_depth=[p.sky_depth for p in parts])


def stage(config: Config) -> Stage:
    return Stage(name="sky", config=config, deps=("ingest", "depth_samples", "superpixels"),
                 per_image=_per_image, merge=_merge, count=_count, version="1")
