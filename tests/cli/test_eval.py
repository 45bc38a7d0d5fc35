"""`ibr eval` on a packaged dataset written to disk."""

from __future__ import annotations

import json

import pytest

from cli.eval import main  # noqa: E402
from proto.package import write_package  # noqa: E402
from tests.render.synthetic_scene import make_package


@pytest.fixture(scope="module")
def package_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("pkg")
    write_package(out, make_package(width=64, height=48), {"format_version": 1, "images": [], "timings": {}})
    return out


def test_eval_writes_a_strict_json_report(package_dir, tmp_path, capsys):
    report = tmp_path / "r.json"
    rc = main(
        [
            str(package_dir),
            "--modes",
            "ours-nosynth,nearest,ulr",
            "--views",
            "1,2",
            "--timing-views",
            "0",
            "--json",
            str(report),
            "--images",
            str(tmp_path / "img"),
        ]
    )
    assert rc == 0
    table = capsys.readouterr().out
    assert "ours-nosynth" in table and "nearest" in table
    doc = json.loads(report.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert set(doc["modes"]) == {"ours-nosynth", "nearest", "ulr"}
    assert doc["modes"]["nearest"]["n_views"] == 2
    # the synthetic package has no proxy mesh: ulr renders fallback frames and the report says so
    assert doc["modes"]["ulr"]["n_errors"] == 2
    assert all("proxy_mesh" in r["error"] for r in doc["rows"] if r["mode"] == "ulr")
    assert doc["command"].startswith("ibr eval")
    assert len(list((tmp_path / "img").glob("*.png"))) == 2


def test_strict_on_a_package_needs_the_photos(package_dir, capsys):
    assert main([str(package_dir), "--strict", "--timing-views", "0"]) == 2
    assert "--photos" in capsys.readouterr().err


def test_missing_dataset_is_a_clear_error(tmp_path, capsys):
    assert main([str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_an_unknown_mode_is_refused_with_the_known_ones(package_dir, tmp_path, capsys):
    """Not scored as a black frame (PSNR ≈ 6): refused before anything renders, nothing written."""
    report = tmp_path / "r.json"
    assert main([str(package_dir), "--modes", "global,ours", "--json", str(report)]) == 2
    err = capsys.readouterr().err
    assert "unknown mode 'global'" in err and "'ours'" in err and "'videomesh'" in err
    assert not report.exists()
