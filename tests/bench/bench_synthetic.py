"""Speed of the synthetic street simulator (benchmark, not in the default run).

    .venv/bin/python tests/bench/bench_synthetic.py [--preset tiny] [--repeats 3]
    .venv/bin/pytest -m bench tests/bench/bench_synthetic.py      # asserts the bar

Bar: the `tiny` preset (what the unit tests and the browser tests render) in under 15 s of wall time
(about 2 s uncontended on 2 cores; generous for a shared machine). Wall time = `render_scene` from the
spec to the written folder (photos, depth, semantics, novel views, cameras.json).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import pytest

from worker.synthetic import load_preset, render_scene

TINY_BAR_S = 15.0


def time_preset(preset: str, out: Path, repeats: int = 1) -> list[float]:
    """Wall seconds of `render_scene(load_preset(preset))`, once per repeat, each into a fresh folder."""
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        render_scene(load_preset(preset), out / f"{preset}-{i}")
        times.append(time.perf_counter() - t0)
    return times


@pytest.mark.bench
def test_tiny_renders_in_under_15_s(tmp_path: Path) -> None:
    (seconds,) = time_preset("tiny", tmp_path)
    assert seconds < TINY_BAR_S, f"tiny took {seconds:.1f} s (bar {TINY_BAR_S:.0f} s)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        times = time_preset(args.preset, Path(tmp), args.repeats)
    print(json.dumps({"preset": args.preset, "seconds": [round(t, 2) for t in times],
                      "median_s": round(statistics.median(times), 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
