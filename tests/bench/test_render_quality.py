"""Quality bars (benchmark, not in the default run): on the real datasets, leave-one-out, "ours" must
score at least as well as every baseline in mean PSNR and mean SSIM.

    .venv/bin/pytest -m bench tests/bench/test_render_quality.py

Builds each dataset into $IBR_BENCH_WORK/NAME (default: pytest's tmp dir; reuse a folder to skip the
builds on a rerun) and evaluates every photo at full resolution on the reference backend (~5 min per
dataset on the 2-core machine). docs/benchmarks.md reports the numbers and explains any failure.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import shared_dataset

from cli.eval import build_package
from evaluation.leave_one_out import EvalOptions, evaluate_package

BASELINES = ("ulr", "videomesh", "nearest")


@pytest.mark.bench
@pytest.mark.parametrize("name", ["fountain-P11", "entry-P10", "Herz-Jesus-P8"])
def test_ours_is_at_least_as_good_as_every_baseline(name, tmp_path_factory):
    ds = shared_dataset(name)
    work = Path(os.environ.get("IBR_BENCH_WORK", str(tmp_path_factory.mktemp("bench")))) / name
    package = build_package(ds / "images", work, None)
    rep = evaluate_package(package, EvalOptions(modes=("ours", *BASELINES), timing_views=0))
    ours = rep["modes"]["ours"]
    losses = [
        f"{b} {k} {rep['modes'][b][k]:.4f} > ours {ours[k]:.4f}"
        for b in BASELINES
        for k in ("psnr", "ssim")
        if rep["modes"][b][k] > ours[k]
    ]
    assert not losses, f"{name}: " + "; ".join(losses)
