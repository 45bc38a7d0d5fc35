"""Issue-2 bars on a build: registration and camera accuracy, MVS density, stage times, and (on a
synthetic scene) sample depth accuracy and tree coverage against ground truth.

    # real dataset: calibration vs cameras.json, MVS/SfM ratio, stage times
    .venv/bin/ibr build ../shared/datasets/fountain-P11/images /tmp/b/fountain --until superpixels
    .venv/bin/python tests/bench/bench_reconstruction.py /tmp/b/fountain \
        --gt-cameras ../shared/datasets/fountain-P11/cameras.json

    # synthetic scene (known cameras isolate the MVS error): sample accuracy and tree coverage
    .venv/bin/ibr synth street /tmp/s
    .venv/bin/ibr build /tmp/s/images /tmp/b/street --cameras /tmp/s/cameras.json --until superpixels
    .venv/bin/python tests/bench/bench_reconstruction.py /tmp/b/street --scene /tmp/s

Stage outputs are read back from the build's cache (the same pipeline, so nothing is recomputed).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from proto.cameras import load_cameras_json, similarity_align
from worker.artifacts import SOURCE_MVS, SOURCE_SFM, DenseDepth, DepthSamples
from worker.build import make_pipeline

TREE_CLASS = 3  # worker/synthetic/scene.py


def calibration_report(manifest: dict, gt_cameras: Path) -> dict:
    gt = load_cameras_json(str(gt_cameras))
    reg = [e for e in manifest["images"] if e["registered"]]
    est = np.array([-np.array(e["R"]).T @ np.array(e["t"]) for e in reg])
    ref = np.array([gt[e["file"]].center for e in reg])
    s, R, t = similarity_align(est, ref)
    rms = float(np.sqrt(np.mean(np.sum((s * est @ R.T + t - ref) ** 2, axis=1))))
    diameter = max(float(np.linalg.norm(a - b)) for a in ref for b in ref)
    ratios = [e["n_samples_mvs"] / max(e["n_samples_sfm"], 1) for e in reg]
    return {
        "registered": f"{len(reg)}/{len(manifest['images'])}",
        "rms_centre_error_fraction_of_diameter": rms / diameter,
        "mvs_over_sfm_min": min(ratios),
        "mvs_over_sfm_median": float(np.median(ratios)),
        "sfm_samples_median": float(np.median([e["n_samples_sfm"] for e in reg])),
        "mvs_samples_median": float(np.median([e["n_samples_mvs"] for e in reg])),
    }


def synthetic_report(dense: DenseDepth, samples: DepthSamples, scene: Path) -> dict:
    rel, tree_cov = [], []
    for i, (d, s) in enumerate(zip(dense.depth, samples.images, strict=True)):
        gt = np.load(scene / "depth" / f"{i:04d}.npy")
        sem = np.asarray(Image.open(scene / "semantics" / f"{i:04d}.png"))
        x = np.rint(s.xy).astype(int)
        keep = np.isin(s.source, (SOURCE_SFM, SOURCE_MVS))
        g = gt[x[keep, 1], x[keep, 0]]
        ok = g > 0
        rel.append(np.abs(s.depth[keep][ok] - g[ok]) / g[ok])
        tree = sem == TREE_CLASS
        if d is not None and tree.any():
            tree_cov.append(float(((d > 0) & tree).sum() / tree.sum()))
    r = np.concatenate(rel)
    return {
        "samples": int(len(r)),
        "median_relative_error": float(np.median(r)),
        "fraction_over_10pct": float((r > 0.1).mean()),
        "tree_pixels_covered_mean": float(np.mean(tree_cov)) if tree_cov else 0.0,
        "tree_pixels_covered_max": float(np.max(tree_cov)) if tree_cov else 0.0,
    }


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("build", type=Path, help="OUT_DIR of an `ibr build` (at least --until superpixels)")
    ap.add_argument("--gt-cameras", type=Path, help="cameras.json to compare calibration against")
    ap.add_argument("--scene", type=Path, help="synthetic scene folder (ground-truth depth/semantics)")
    args = ap.parse_args(argv)
    manifest = json.loads((args.build / "manifest.json").read_text())
    five = ("ingest", "calibrate", "densify", "depth_samples", "superpixels")
    report: dict = {"timings": manifest["timings"],
                    "five_stage_total_s": sum(manifest["timings"].get(k, 0.0) for k in five)}
    if args.gt_cameras:
        report["calibration"] = calibration_report(manifest, args.gt_cameras)
    if args.scene:
        photos = args.scene / "images"
        pipe = make_pipeline(photos, args.build, args.scene / "cameras.json", until="depth_samples")
        res = pipe.run(until="depth_samples")
        report["synthetic"] = synthetic_report(res["densify"], res["depth_samples"], args.scene)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
