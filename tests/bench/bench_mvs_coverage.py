"""MVS accuracy and per-class coverage of a synthetic scene's build (the issue-2 checks, per class).

    .venv/bin/python tests/bench/bench_mvs_coverage.py SCENE BUILD [--set densify.texture_margin=3 ...]

SCENE is an `ibr synth` output folder (images/, cameras.json, depth/*.npy, semantics/*.png); BUILD a
build folder whose cache is reused (densify and depth_samples rerun when --set changes them). Prints
one JSON object: MVS sample count, median relative depth error, share > 10 % off, the largest share
of tree pixels with dense depth in any image, and per ground-truth class the share of pixels with
dense depth (after the consistency check) over all images.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image

from worker.artifacts import SOURCE_MVS
from worker.build import BuildConfig, make_pipeline

CLASSES = {1: "facade", 2: "ground", 3: "tree", 4: "car", 5: "pole"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", type=Path)
    ap.add_argument("build", type=Path)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    bc = BuildConfig()
    for s in args.set:
        bc.set(s)
    pipe = make_pipeline(args.scene / "images", args.build, args.scene / "cameras.json", bc,
                         until="depth_samples")
    ing, samples, dense = pipe.result("ingest"), pipe.result("depth_samples"), pipe.result("densify")
    rel, tree_cover = [], []
    pixels = {c: [0, 0] for c in CLASSES}
    for i, name in enumerate(ing.names):
        stem = Path(name).stem
        gt = np.load(args.scene / "depth" / f"{stem}.npy")
        sem = np.asarray(Image.open(args.scene / "semantics" / f"{stem}.png"))
        s = samples.images[i]
        mvs = s.source == SOURCE_MVS
        x, y = np.rint(s.xy[mvs]).astype(int).T
        g = gt[y, x]
        ok = np.isfinite(g) & (g > 0)
        rel.append(np.abs(s.depth[mvs][ok] - g[ok]) / g[ok])
        d = dense.depth[i]
        if d is None:
            continue
        for c in CLASSES:
            m = sem == c
            pixels[c][0] += int(m.sum())
            pixels[c][1] += int(((d > 0) & m).sum())
        tree = sem == 3
        if tree.any():
            tree_cover.append(float(((d > 0) & tree).sum() / tree.sum()))
    r = np.concatenate(rel) if rel else np.zeros(0)
    print(json.dumps({
        "mvs_samples": int(len(r)),
        "median_rel_err": float(np.median(r)) if len(r) else None,
        "share_over_10pct": float((r > 0.10).mean()) if len(r) else None,
        "max_tree_cover": max(tree_cover) if tree_cover else None,
        "dense_coverage_by_class": {CLASSES[c]: (b / a if a else None) for c, (a, b) in pixels.items()},
    }))


if __name__ == "__main__":
    main()
