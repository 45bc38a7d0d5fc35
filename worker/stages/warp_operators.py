"""warp_operators: the per-superpixel local shape-preserving warp operators W (ṽ = W·q), per image.

The math (grid, energy, regulariser, degenerate cases) is in worker.warp_math. This stage feeds it the
superpixel labels and ALL samples of the image after depth synthesis (operator columns index into
Synthesis.images[i].samples) and skips superpixels that synthesis flagged SP_UNUSABLE. Unregistered
images get an empty warp (every superpixel unusable).

Default cell size 10 px: with SLIC region size 20 most superpixels get 3×3 cells (16 vertices, 18
triangles): on fountain-P11 ~20k triangles and ~2.8 MB of operators per 768×512 image, ~0.1 s CPU —
within the renderer's budget of ~100k triangles for 4 images, at 8 % more held-out error (p90) than
7.5 px cells. See docs/dataset-format.md ("Warp operators") for the measurement and its command.

Version 3: data_weight 4 → 16, max_samples 24 → 48 and depth-outlier rejection
(max_depth_deviation 0.1) — a superpixel's samples on the far side of a depth edge no longer shear its
grid. fountain-P11 leave-one-out, views 3 and 7 (`ours`, operators refitted on the same samples):
SSIM 0.8208 → 0.8294, PSNR 25.35 → 25.44 dB; operators ~5.8 MB per 768×512 image (was ~2.9).

Version 4: up to 16 seam samples per superpixel (WarpParams.seam_samples: close-depth samples of its
neighbours within 5 px, so adjacent superpixels of one surface meet where they should) and at most
32 own samples (48 measured no better once seam samples are in; keeps the package within 8 MB per
image). entry-P10 leave-one-out views 4–7, `ours`, with depth_synthesis v3: SSIM 0.7959 → 0.8023
(32 + 16) / 0.8025 (48 + 16), within 3 px; with depth_synthesis v3's final rule, radius 3 → 5 px:
entry views 4–7 0.7951 → 0.7963, Herz-Jesus views 0–4 0.7543 → 0.7551, street views 1, 3–5
0.6859 → 0.6867 (docs/benchmarks.md "Round 4"); 24 own samples instead of 32 changed these by
≤ 0.0003. Package: entry-P10 6.4 → 7.1 MB per image, fountain-P11 7.76 → 7.68.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from worker.artifacts import (
    SP_UNUSABLE,
    Calibration,
    ImageWarp,
    Ingested,
    Superpixels,
    Synthesis,
    Warps,
)
from worker.pipeline import Stage
from worker.warp_math import WarpParams, WarpStats, compute_image_warp

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config(WarpParams):
    """The stage's options: every field of worker.warp_math.WarpParams (documented there), with the
    product's measured defaults where they differ from the thesis's (see the module docstring)."""

    data_weight: float = 16.0
    """wp, weight of the reprojection term (thesis: 4; 16 measured better, see the module docstring)."""
    max_samples: int = 24
    """Cap on the own samples per superpixel's operator (spatially stratified over the grid cells)."""
    seam_samples: int = 16
    """Cap on the neighbours' samples added per superpixel (see WarpParams.seam_samples)."""
    seam_radius: float = 5.0
    """How far outside its region a superpixel takes seam samples (3 px: −0.001 SSIM, see below)."""
    max_depth_deviation: float = 0.1
    """Samples deviating from their superpixel's median depth by more than this fraction are not
    fitted (outliers / the far side of a straddled depth edge shear the grid); inf: fit all."""

    def params(self) -> WarpParams:
        return WarpParams(**asdict(self))


def empty_warp(n_superpixels: int, cell_size: float) -> ImageWarp:
    """An ImageWarp in which every superpixel is unusable."""
    z64 = np.zeros(n_superpixels + 1, np.int64)
    return ImageWarp(grid_origin=np.zeros((n_superpixels, 2), np.float32),
                     grid_shape=np.zeros((n_superpixels, 2), np.int32), cell_size=float(cell_size),
                     vertex_offset=z64, sample_offset=z64.copy(), sample_index=np.zeros(0, np.int32),
                     operator_offset=z64.copy(), operators=np.zeros(0, np.complex64),
                     condition_numbers=np.zeros(n_superpixels, np.float32))


def _count(ingest: Ingested, **_: Any) -> int:
    return len(ingest.images)


def _per_image(config: Config, i: int, ingest: Ingested, calibrate: Calibration, superpixels: Superpixels,
               depth_synthesis: Synthesis) -> tuple[ImageWarp, dict[str, float]]:
    sp = superpixels.images[i]
    syn = depth_synthesis.images[i]
    t0 = time.perf_counter()
    if calibrate.cameras[i] is None:
        log.info("warp %s: unregistered image, no operators", ingest.names[i])
        return empty_warp(sp.count, config.cell_size), {"time_s": 0.0, "usable": 0.0,
                                                        "superpixels": float(sp.count)}
    usable = (np.asarray(syn.sp_flags) & SP_UNUSABLE) == 0
    warp, stats = compute_image_warp(sp.labels, syn.samples.xy, config.params(), usable=usable,
                                     n_superpixels=sp.count, sample_depth=syn.samples.depth)
    dt = time.perf_counter() - t0
    log.info("warp %s: %d/%d superpixels usable (%d borrowed neighbours, %d degenerate dropped), "
             "%d triangles, %.1f MB operators, worst condition number %.3g, %.2f s", ingest.names[i],
             stats.n_usable, stats.n_superpixels, stats.n_borrowed, stats.n_degenerate_unusable,
             stats.triangles, stats.operator_bytes / 1e6, stats.worst_condition_number, dt)
    return warp, _stats_dict(stats, dt)


def _stats_dict(stats: WarpStats, dt: float) -> dict[str, float]:
    return {"time_s": dt, "usable": float(stats.n_usable), "superpixels": float(stats.n_superpixels),
            "no_samples": float(stats.n_no_samples), "borrowed": float(stats.n_borrowed),
            "degenerate_unusable": float(stats.n_degenerate_unusable),
            "worst_condition_number": stats.worst_condition_number, "triangles": float(stats.triangles),
            "operator_bytes": float(stats.operator_bytes)}


def _merge(config: Config, parts: list[tuple[ImageWarp, dict[str, float]]], **_: Any) -> Warps:
    per = [p[1] for p in parts]
    totals = {k: float(sum(s.get(k, 0.0) for s in per))
              for k in ("usable", "superpixels", "no_samples", "borrowed", "degenerate_unusable",
                        "triangles", "operator_bytes")}
    totals["worst_condition_number"] = float(max((s.get("worst_condition_number", 0.0) for s in per),
                                                 default=0.0))
    times = [s["time_s"] for s in per]
    totals["time_per_image_max_s"] = float(max(times, default=0.0))
    totals["time_total_s"] = float(sum(times))
    return Warps(images=[p[0] for p in parts], stats=totals)


def stage(config: Config) -> Stage:
    return Stage(name="warp_operators", config=config,
                 deps=("ingest", "calibrate", "superpixels", "depth_synthesis"),
                 per_image=_per_image, merge=_merge, count=_count, version="4")
