"""Benchmark of the warp operators on a real build: time per image, storage, conditioning, and the
cell-size trade-off (triangles and bytes vs held-out reprojection error).

    .venv/bin/python tests/bench/bench_warp_operators.py BUILD_DIR [--images N] [--cells 5,7.5,10,12.5,15,20]

BUILD_DIR is an `ibr build ... --until warp_operators` output folder (its cache/ is reused: nothing
upstream is recomputed). Quality metric: for image i warped into the view of camera i+1, the samples of
each superpixel that its operator did NOT use are moved with the warped grid (barycentric in the
rendered triangles, as the rasteriser does) and compared with their own depth-based reprojection; the
median and 90th percentile of that distance (pixels) say how faithfully a cell size follows the scene.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from worker.build import make_pipeline
from worker.warp_math import (
    WarpParams,
    assign_samples,
    compute_image_warp,
    interpolation_weights,
    warped_vertices,
)

DATASETS = Path(__file__).resolve().parents[2] / ".." / "shared" / "datasets"


def held_out_error(warp, labels, xy, depth, cam, novel) -> np.ndarray:
    """Distance (px) between the warped and the true novel-view position of samples unused by W."""
    q_xy, z = novel.project(cam.backproject(xy, depth))
    q = q_xy[:, 0] + 1j * q_xy[:, 1]
    sp = assign_samples(labels, xy)
    used = np.zeros(len(xy), bool)
    used[warp.sample_index] = True
    ok = (sp >= 0) & ~used & np.isfinite(q) & (z > 0)
    ok &= warp.grid_shape[np.maximum(sp, 0), 0] > 0
    # only superpixels whose samples are all in front of the novel camera (others are dropped)
    q_all = np.where(np.isfinite(q), q, 0)
    v = warped_vertices(warp, q_all)
    idx = np.flatnonzero(ok)
    s = sp[idx]
    errs = np.empty(len(idx))
    for key in np.unique(warp.grid_shape[s, 0] * 1000 + warp.grid_shape[s, 1]):
        m = (warp.grid_shape[s, 0] * 1000 + warp.grid_shape[s, 1]) == key
        nx, ny = int(warp.grid_shape[s[m][0], 0]), int(warp.grid_shape[s[m][0], 1])
        local = (xy[idx[m]] - warp.grid_origin[s[m]]) / warp.cell_size
        vid, w = interpolation_weights(local, nx, ny, "barycentric")
        pos = (v[warp.vertex_offset[s[m]][:, None] + vid] * w).sum(axis=1)
        errs[m] = np.abs(pos - q[idx[m]])
    return errs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("build_dir", type=Path)
    ap.add_argument("--photos", type=Path, default=DATASETS / "fountain-P11" / "images")
    ap.add_argument("--images", type=int, default=4)
    ap.add_argument("--cells", default="5,7.5,10,12.5,15,20")
    ap.add_argument("--interpolation", default="bilinear")
    ap.add_argument("--regularizer", type=float, default=0.01)
    args = ap.parse_args()
    pipe = make_pipeline(args.photos, args.build_dir, until="warp_operators")
    ingest, calib = pipe.result("ingest"), pipe.result("calibrate")
    sps, syn = pipe.result("superpixels"), pipe.result("depth_synthesis")
    n = min(args.images, len(ingest.names) - 1)
    rows = []
    for cell in [float(c) for c in args.cells.split(",")]:
        params = WarpParams(cell_size=cell, interpolation=args.interpolation,
                            regularizer_weight=args.regularizer)
        times, errs, tris, nbytes, conds = [], [], [], [], []
        for i in range(n):
            labels, samples = sps.images[i].labels, syn.images[i].samples
            usable = (syn.images[i].sp_flags & 16) == 0
            best = np.inf
            for _ in range(3):  # CPU time of this process: robust to other processes on a shared machine
                t0 = time.process_time()
                warp, stats = compute_image_warp(labels, samples.xy, params, usable=usable,
                                                 n_superpixels=sps.images[i].count)
                best = min(best, time.process_time() - t0)
            times.append(best)
            tris.append(stats.triangles)
            nbytes.append(stats.operator_bytes)
            conds.append(stats.worst_condition_number)
            errs.append(held_out_error(warp, labels, samples.xy.astype(np.float64),
                                       samples.depth.astype(np.float64), calib.cameras[i],
                                       calib.cameras[i + 1]))
        e = np.concatenate(errs)
        rows.append({"cell_size": cell, "cpu_s_per_image_max": round(max(times), 3),
                     "cpu_s_per_image_median": round(float(np.median(times)), 3),
                     "triangles_per_image": int(np.mean(tris)),
                     "operator_MB_per_image": round(np.mean(nbytes) / 1e6, 2),
                     "worst_condition_number": round(max(conds), 1),
                     "held_out_error_px_median": round(float(np.median(e)), 3),
                     "held_out_error_px_p90": round(float(np.percentile(e, 90)), 3),
                     "held_out_samples": len(e)})
        print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    main()
