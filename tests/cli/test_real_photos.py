"""One real photo set through every command, as a user would run them: fountain-P11's photos alone
(no cameras) → `ibr build` (the session fixture, tests/conftest.py) → `ibr inspect` → `ibr eval`
leave-one-out on two views with both backends. The GL/reference agreement on the same package is
tests/render/test_agreement.py::test_backends_agree_on_the_fountain_package.

Bounds are loose against the measured values (docs/benchmarks.md: ours 25.1–25.3 dB, 0.83–0.86 SSIM
on views 3 and 7; nearest 22.1 dB, SfM varies run to run by about ±0.2 dB)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli.eval import main as eval_main
from cli.inspect import main as inspect_main

pytestmark = pytest.mark.slow

VIEWS = "3,7"


def test_inspect_verifies_the_real_package(
    fountain_package: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert inspect_main([str(fountain_package), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["verified"] and len(summary["images"]) == 11
    synthesis = summary["depth_synthesis"]
    assert synthesis["targets"] > 0 and 0.5 <= synthesis["filled_fraction"] <= 1.0
    assert 1.0 <= summary["warp"]["worst_condition_number"] < 1e6
    assert summary["points"] > 3000 and summary["correspondences"] > 0
    assert summary["bytes_per_image"] < 10e6


@pytest.fixture(scope="module")
def reports(fountain_package: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """`ibr eval` of ours and nearest on views 3 and 7, once per backend."""
    out = tmp_path_factory.mktemp("eval")
    found = {}
    for backend in ("reference", "gl"):
        report = out / f"{backend}.json"
        args = [str(fountain_package), "--modes", "ours,nearest", "--views", VIEWS, "--backend", backend]
        assert eval_main([*args, "--timing-views", "0", "--json", str(report)]) == 0
        found[backend] = json.loads(report.read_text())
    return found


@pytest.mark.parametrize("backend", ["reference", "gl"])
def test_leave_one_out_on_real_photos(reports: dict[str, dict], backend: str) -> None:
    modes = reports[backend]["modes"]
    assert modes["ours"]["n_views"] == 2
    assert modes["ours"]["psnr"] > 23.5 and modes["ours"]["ssim"] > 0.78
    assert modes["ours"]["psnr"] > modes["nearest"]["psnr"] + 1.5
    assert modes["ours"]["ssim"] > modes["nearest"]["ssim"] + 0.1


def test_both_backends_score_the_same(reports: dict[str, dict]) -> None:
    ref, gl = reports["reference"]["modes"]["ours"], reports["gl"]["modes"]["ours"]
    assert gl["psnr"] == pytest.approx(ref["psnr"], abs=0.1)
    assert gl["ssim"] == pytest.approx(ref["ssim"], abs=0.005)
