"""Pipeline: caching, invalidation by config, per-image parts, timings, no cache on failure."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from worker.pipeline import Pipeline, Stage


@dataclass(frozen=True)
class Cfg:
    factor: int = 2


class Calls:
    def __init__(self) -> None:
        self.log: list[str] = []


def make_stages(calls: Calls, factor_b: int = 2, fail_a: bool = False) -> list[Stage]:
    def run_a(cfg: Cfg, photos: list[int]) -> list[int]:
        calls.log.append("a")
        if fail_a:
            raise RuntimeError("boom")
        return [p * cfg.factor for p in photos]

    def part_b(cfg: Cfg, i: int, a: list[int]) -> int:
        calls.log.append(f"b{i}")
        return a[i] * cfg.factor

    def merge_b(cfg: Cfg, parts: list[int], a: list[int]) -> list[int]:
        return list(parts)

    def run_c(cfg: Cfg, b: list[int]) -> int:
        calls.log.append("c")
        return sum(b)

    return [
        Stage("a", Cfg(), deps=("photos",), run=run_a),
        Stage("b", Cfg(factor_b), deps=("a",), per_image=part_b, merge=merge_b, count=lambda a: len(a)),
        Stage("c", Cfg(), deps=("b",), run=run_c),
    ]


def pipe(tmp: Path, calls: Calls, **kw: object) -> Pipeline:
    return Pipeline(stages=make_stages(calls, **kw), cache_dir=tmp / "cache", source_key="k",  # type: ignore[arg-type]
                    inputs={"photos": [1, 2, 3]})


def test_rerun_uses_the_cache(tmp_path: Path) -> None:
    calls = Calls()
    assert pipe(tmp_path, calls).run()["c"] == (2 + 4 + 6) * 2
    assert calls.log == ["a", "b0", "b1", "b2", "c"]
    again = pipe(tmp_path, calls)
    assert again.run()["c"] == 24
    assert calls.log == ["a", "b0", "b1", "b2", "c"]  # nothing recomputed
    assert again.cached == {"a": True, "b": True, "c": True}


def test_config_change_reruns_that_stage_and_downstream_only(tmp_path: Path) -> None:
    calls = Calls()
    pipe(tmp_path, calls).run()
    calls.log.clear()
    assert pipe(tmp_path, calls, factor_b=3).run()["c"] == (2 + 4 + 6) * 3
    assert calls.log == ["b0", "b1", "b2", "c"]


def test_per_image_parts_are_cached_individually(tmp_path: Path) -> None:
    calls = Calls()
    p = pipe(tmp_path, calls)
    assert p.image_count("b") == 3
    p.run_image("b", 1)  # what a fanned-out queue task does
    calls.log.clear()
    pipe(tmp_path, calls).run()
    assert calls.log == ["b0", "b2", "c"]


def test_until_stops_early_and_timings_are_recorded(tmp_path: Path) -> None:
    calls = Calls()
    p = pipe(tmp_path, calls)
    out = p.run(until="b")
    assert "c" not in out and calls.log == ["a", "b0", "b1", "b2"]
    assert set(p.timings) == {"a", "b"} and all(t >= 0 for t in p.timings.values())


def test_progress_reports_each_stage_from_zero_to_one(tmp_path: Path) -> None:
    seen: list[tuple[str, float]] = []
    p = pipe(tmp_path, Calls())
    p.progress = lambda name, frac: seen.append((name, frac))
    p.run()
    for name in "abc":
        fr = [f for n, f in seen if n == name]
        assert fr[0] == 0.0 and fr[-1] == 1.0 and fr == sorted(fr)


def test_a_failing_stage_leaves_no_cache(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"):
        pipe(tmp_path, Calls(), fail_a=True).run()
    assert not (tmp_path / "cache").exists()


def test_a_corrupt_cache_entry_is_recomputed(tmp_path: Path) -> None:
    calls = Calls()
    pipe(tmp_path, calls).run()
    for f in (tmp_path / "cache" / "c").iterdir():
        f.write_bytes(b"not a pickle")
    calls.log.clear()
    assert pipe(tmp_path, calls).run()["c"] == 24
    assert calls.log == ["c"]
