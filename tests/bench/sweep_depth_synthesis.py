"""Parameter sweep for depth synthesis: fill rate, time and (with ground truth) error vs naive fill.

    .venv/bin/python tests/bench/sweep_depth_synthesis.py fountain BUILD SPEC...
    .venv/bin/python tests/bench/sweep_depth_synthesis.py street SCENE_DIR BUILD SPEC...

SPEC is "default" or comma-separated Config fields, e.g. "histogram_bins=12,path_limit=1.0". BUILD must
hold a cached `ibr build ... --until superpixels` of the photos (fountain: ../shared/datasets/fountain-P11;
street: SCENE_DIR/images with --cameras SCENE_DIR/cameras.json). Errors: median relative depth error of
synthesized samples on superpixels with no reconstructed sample, and of naive fill at the same pixels.
Runs without sky (synthesis alone). Prints one JSON line per SPEC.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

from worker.artifacts import SOURCE_SYNTH
from worker.build import BuildConfig, make_pipeline
from worker.stages.depth_synthesis import Config, naive_fill, sample_pixels, synthesize_image


def load(photos: Path, build: Path, cams: Path | None):
    pipe = make_pipeline(photos, build, cams, BuildConfig(), until="superpixels")
    return pipe.result("ingest"), pipe.result("depth_samples"), pipe.result("superpixels")


def evaluate(data, cfg: Config, gtdir: Path | None = None) -> dict[str, float]:
    ing, smp, sps = data
    filled = targets = 0.0
    times: list[float] = []
    err: list[float] = []
    naive_err: list[float] = []
    for i, name in enumerate(ing.names):
        sp = sps.images[i]
        s = smp.images[i]
        t0 = time.perf_counter()
        r, st = synthesize_image(ing.images[i], sp, s, cfg, seed=(0, i))
        times.append(time.perf_counter() - t0)
        filled += st["filled"]
        targets += st["targets"]
        if gtdir is None:
            continue
        gt = np.load(gtdir / "depth" / (Path(name).stem + ".npy"))
        pix, ok = sample_pixels(s, sp.labels.shape)
        has = np.bincount(sp.labels.reshape(-1)[pix[ok]], minlength=sp.count) > 0
        m = r.samples.source == SOURCE_SYNTH
        xy = np.rint(r.samples.xy[m]).astype(int)
        own = sp.labels[xy[:, 1], xy[:, 0]]
        g = gt[xy[:, 1], xy[:, 0]]
        nv = naive_fill(sp, s, cfg.target_fraction)[own]
        sel = (g > 0) & ~has[own] & np.isfinite(nv)
        err.extend((np.abs(r.samples.depth[m][sel] - g[sel]) / g[sel]).tolist())
        naive_err.extend((np.abs(nv[sel] - g[sel]) / g[sel]).tolist())
    out = {"filled": round(filled / max(targets, 1), 3), "t_med": round(float(np.median(times)), 3)}
    if err:
        out.update(err=round(float(np.median(err)), 3), naive=round(float(np.median(naive_err)), 3),
                   n=len(err))
    return out


def main() -> None:
    which = sys.argv[1]
    if which == "fountain":
        root = Path(__file__).resolve().parents[2] / ".." / "shared" / "datasets" / "fountain-P11"
        data = load(root / "images", Path(sys.argv[2]), None)
        gt = None
        specs = sys.argv[3:]
    else:
        gt = Path(sys.argv[2])
        data = load(gt / "images", Path(sys.argv[3]), gt / "cameras.json")
        specs = sys.argv[4:]
    for spec in specs:
        kw = dict(a.split("=") for a in spec.split(",")) if spec != "default" else {}
        cfg = Config(**{k: type(getattr(Config(), k))(v) for k, v in kw.items()})
        print(spec, json.dumps(evaluate(data, cfg, gt)), flush=True)


if __name__ == "__main__":
    main()
