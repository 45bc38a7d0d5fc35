"""Benchmark of sky detection + depth synthesis on a built dataset (reconstruction stages cached).

    .venv/bin/python tests/bench/bench_depth_synthesis.py PHOTOS BUILD [--cameras C] [--gt GT_DIR]
        [--set depth_synthesis.histogram_bins=16 ...]

Reuses BUILD's cache up to `superpixels` (run `ibr build PHOTOS BUILD --until superpixels` first), then
runs sky and depth synthesis uncached, timing each image. With --gt (a synthetic scene's folder, with
depth/*.npy ground-truth z-depth and semantics/*.png classes, 0 = sky) it also reports, over the
superpixels without any reconstructed sample, the median relative depth error of the synthesized
samples and of naive fill at the same pixels, and sky precision/recall. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from worker.artifacts import SOURCE_SYNTH
from worker.build import BuildConfig, make_pipeline
from worker.stages import depth_synthesis, sky
from worker.stages.depth_synthesis import naive_fill, sample_pixels, synthesize_image


def _gt_for(gt_dir: Path, name: str, shape: tuple[int, int]) -> tuple[np.ndarray | None, np.ndarray | None]:
    stem = Path(name).stem
    depth = semantics = None
    dp = gt_dir / "depth" / f"{stem}.npy"
    if dp.exists():
        depth = cv2.resize(np.load(dp).astype(np.float32), shape[::-1], interpolation=cv2.INTER_NEAREST)
    sp = gt_dir / "semantics" / f"{stem}.png"
    if sp.exists():
        sem = cv2.imread(str(sp), cv2.IMREAD_UNCHANGED)
        if sem.ndim == 3:
            sem = sem[..., 0]
        semantics = cv2.resize(sem, shape[::-1], interpolation=cv2.INTER_NEAREST)
    return depth, semantics


CLASSES = {0: "sky", 1: "facade", 2: "ground", 3: "tree", 4: "car", 5: "pole"}


def _by_class(err_syn: list[float], err_naive: list[float], cls: list[int],
              cls_sp: dict[int, list[int]]) -> dict[str, dict[str, float | int | None]]:
    """Per ground-truth class: depthless synthesized samples, their median error and naive's, and the
    share of the class's superpixels (by majority class) holding any reconstructed sample."""
    e_s, e_n, c = np.asarray(err_syn), np.asarray(err_naive), np.asarray(cls, dtype=np.int64)
    out: dict[str, dict[str, float | int | None]] = {}
    for k, name in CLASSES.items():
        m = c == k
        n_sp, n_has = cls_sp.get(k, [0, 0])
        out[name] = {
            "samples": int(m.sum()),
            "synth": float(np.median(e_s[m])) if m.any() else None,
            "naive": float(np.median(e_n[m])) if m.any() else None,
            "superpixels_with_depth": n_has / n_sp if n_sp else None,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("photos", type=Path)
    ap.add_argument("build", type=Path)
    ap.add_argument("--cameras", type=Path)
    ap.add_argument("--gt", type=Path)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    bc = BuildConfig()
    for s in args.set:
        bc.set(s)
    syn_cfg: depth_synthesis.Config = bc.for_stage("depth_synthesis")
    sky_cfg: sky.Config = bc.for_stage("sky")
    pipe = make_pipeline(args.photos, args.build, args.cameras, bc, until="superpixels")
    ing = pipe.result("ingest")
    samples = pipe.result("depth_samples")
    sps = pipe.result("superpixels")

    times, sky_times = [], []
    totals = {"targets": 0.0, "filled": 0.0, "holes": 0.0, "sky_superpixels": 0.0}
    err_syn, err_naive, err_syn_all = [], [], []
    cls_syn: list[int] = []  # ground-truth class of each depthless synthesized sample
    cls_sp: dict[int, list[int]] = {}  # class → [superpixels, superpixels with a reconstructed sample]
    sky_ran, sky_reasons = [], []
    sky_tp = sky_gt = sky_fp = sky_neg = 0
    superpixel_counts = []
    cams = pipe.result("calibrate").cameras
    for i, name in enumerate(ing.names):
        img, sp, smp = ing.images[i], sps.images[i], samples.images[i]
        superpixel_counts.append(sp.count)
        nb = [(ing.images[j], cams[j]) for j in sky.nearest_views(i, cams, sky_cfg.consistency_views)]
        sk = sky.detect_sky(img, sp, smp, sky_cfg, camera=cams[i], neighbours=[(a, c) for a, c in nb if c])
        sky_times.append(sk.time_s)
        sky_ran.append(sk.ran)
        sky_reasons.append(sk.reason)
        t0 = time.perf_counter()
        res, st = synthesize_image(img, sp, smp, syn_cfg, sky_mask=sk.mask if sk.ran else None,
                                   sky_depth=sk.sky_depth, seed=(syn_cfg.seed, i))
        times.append(time.perf_counter() - t0)
        for k in totals:
            totals[k] += st[k]
        if args.gt is None:
            continue
        gt_depth, gt_sem = _gt_for(args.gt, name, sp.labels.shape)
        if gt_sem is not None:
            truth = gt_sem == 0
            mask = sk.mask if (sk.ran and sk.mask is not None) else np.zeros_like(truth)
            sky_tp += int((mask & truth).sum())
            sky_gt += int(truth.sum())
            sky_fp += int((mask & ~truth).sum())
            sky_neg += int((~truth).sum())
        if gt_depth is None:
            continue
        # superpixels with no reconstructed sample at all
        pix, ok = sample_pixels(smp, sp.labels.shape)
        has = np.bincount(sp.labels.reshape(-1)[pix[ok]], minlength=sp.count) > 0
        synth = res.samples.source == SOURCE_SYNTH
        xy = np.rint(res.samples.xy[synth]).astype(np.int64)
        owner = sp.labels[xy[:, 1], xy[:, 0]]
        gt = gt_depth[xy[:, 1], xy[:, 0]]
        valid = np.isfinite(gt) & (gt > 0)
        if gt_sem is not None:
            valid &= gt_sem[xy[:, 1], xy[:, 0]] != 0  # no ground-truth depth in the sky
        d = res.samples.depth[synth].astype(np.float64)
        naive = naive_fill(sp, smp, syn_cfg.target_fraction)[owner]
        rel = np.abs(d - gt) / np.where(valid, gt, 1.0)
        err_syn_all.extend(rel[valid].tolist())
        sel = valid & ~has[owner] & np.isfinite(naive)
        err_syn.extend(rel[sel].tolist())
        err_naive.extend((np.abs(naive[sel] - gt[sel]) / gt[sel]).tolist())
        if gt_sem is not None:
            cls_syn.extend(gt_sem[xy[sel, 1], xy[sel, 0]].tolist())
            # each superpixel's majority ground-truth class
            major = np.argmax(np.stack([np.bincount(sp.labels.reshape(-1), weights=(gt_sem == c).reshape(-1),
                                                    minlength=sp.count) for c in range(6)]), 0)
            for c in range(6):
                row = cls_sp.setdefault(c, [0, 0])
                row[0] += int((major == c).sum())
                row[1] += int((has & (major == c)).sum())

    out = {
        "images": len(ing.names),
        "superpixels_median": float(np.median(superpixel_counts)),
        "image_size": list(ing.images[0].shape[:2]) if ing.images else [],
        **totals,
        "filled_fraction": totals["filled"] / totals["targets"] if totals["targets"] else 1.0,
        "synthesis_time_median_s": float(np.median(times)),
        "synthesis_time_max_s": float(np.max(times)),
        "sky_time_median_s": float(np.median(sky_times)),
        "sky_ran": sky_ran,
        "sky_reasons": sorted(set(sky_reasons)),
    }
    if args.gt is not None:
        out.update({
            "depthless_synth_samples": len(err_syn),
            "median_rel_err_synth_depthless": float(np.median(err_syn)) if err_syn else None,
            "median_rel_err_naive_depthless": float(np.median(err_naive)) if err_naive else None,
            "median_rel_err_synth_all_targets": float(np.median(err_syn_all)) if err_syn_all else None,
            "by_class": _by_class(err_syn, err_naive, cls_syn, cls_sp),
            "sky_recall": sky_tp / sky_gt if sky_gt else None,
            "sky_false_positive_rate": sky_fp / sky_neg if sky_neg else None,
        })
    targets_per_image = totals["targets"] / max(len(ing.names), 1)
    out["targets_per_image"] = targets_per_image
    out["config"] = {"depth_synthesis": vars(syn_cfg), "sky": vars(sky_cfg)}
    print(json.dumps(out, default=str))


if __name__ == "__main__":
    main()
