"""`ibr build` end to end: CLI errors, bad input, and the fountain-P11 bars (registration, accuracy,
MVS density, timings in the manifest)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cli.build import main
from proto.cameras import load_cameras_json, similarity_align
from proto.manifest import STAGE_TIMING_KEYS, read_manifest

DATASETS = Path(__file__).resolve().parents[2] / ".." / "shared" / "datasets"
BAD = {"notes.jpg": "not a JPEG or PNG", "truncated.jpg": "truncated", "tiny.png": "too small",
       "bomb.png": "too large"}


def dataset(name: str) -> Path:
    d = DATASETS / name
    if not (d / "images").is_dir():
        pytest.skip(f"real datasets not found at {DATASETS.resolve()}")
    return d


def write_bad_files(folder: Path, a_jpeg: Path) -> None:
    """A text file renamed .jpg, a truncated JPEG, a 1×1 PNG and a PNG claiming 30000×30000."""
    import struct
    import zlib

    (folder / "notes.jpg").write_text("not a photo")
    data = a_jpeg.read_bytes()
    (folder / "truncated.jpg").write_bytes(data[: len(data) // 3])
    Image.new("RGB", (1, 1)).save(folder / "tiny.png")

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    ihdr = struct.pack(">IIBBBBB", 30000, 30000, 8, 2, 0, 0, 0)
    (folder / "bomb.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) +
                                      chunk(b"IDAT", zlib.compress(b"\0" * 16)) + chunk(b"IEND", b""))


def test_too_few_photos_exit_1_with_one_line_and_only_a_log(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    photos = tmp_path / "photos"
    photos.mkdir()
    Image.new("RGB", (400, 300)).save(photos / "only.jpg")
    (photos / "notes.jpg").write_text("x")
    out = tmp_path / "out"
    assert main([str(photos), str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ibr build: error: only 1 usable photo") and "notes.jpg" in err[-1]
    assert [p.name for p in out.iterdir()] == ["build.log"]


def test_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "p").mkdir()
    assert main([str(tmp_path / "p"), str(tmp_path / "o"), "--set", "densify.nope=1"]) == 2
    assert "no option 'nope'" in capsys.readouterr().err
    assert main([str(tmp_path / "p"), str(tmp_path / "o"), "--cameras", str(tmp_path / "missing.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_missing_photo_folder_is_a_build_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "nope"), str(tmp_path / "o")]) == 1
    assert "not a folder of photos" in capsys.readouterr().err


@pytest.mark.slow
def test_bad_files_are_rejected_by_name_and_the_rest_is_built(tmp_path: Path) -> None:
    d = dataset("fountain-P11")
    photos = tmp_path / "photos"
    photos.mkdir()
    good = sorted((d / "images").iterdir())[3:8]
    for p in good:
        shutil.copy(p, photos / p.name)
    write_bad_files(photos, good[0])
    out = tmp_path / "out"
    # sequential matching (the path for large sets) on a small set: 5 photos > exhaustive_max_images
    assert main([str(photos), str(out), "--until", "superpixels", "--set", "densify.num_planes=48",
                 "--set", "calibrate.exhaustive_max_images=2"]) == 0
    m = read_manifest(str(out / "manifest.json"))
    assert {r["file"]: r["reason"] for r in m["rejected"]}.keys() == BAD.keys()
    for r in m["rejected"]:
        assert BAD[r["file"]] in r["reason"]
        assert any(r["file"] in w for w in m["warnings"])
    assert [e["file"] for e in m["images"]] == [p.name for p in good]
    assert all(e["registered"] and e["n_samples_mvs"] > 0 for e in m["images"])
    log = (out / "build.log").read_text()
    assert all(f"rejected {name}" in log for name in BAD)


@pytest.fixture(scope="module")
def fountain_build(fountain_package: Path) -> tuple[Path, dict]:
    """The whole build of fountain-P11's photos (tests/conftest.py) and its manifest."""
    return fountain_package, read_manifest(str(fountain_package / "manifest.json"))


@pytest.mark.slow
def test_fountain_registers_every_photo_accurately(fountain_build: tuple[Path, dict]) -> None:
    _, m = fountain_build
    gt = load_cameras_json(str(dataset("fountain-P11") / "cameras.json"))
    assert m["calibration"]["mode"] == "sfm" and m["calibration"]["registered"] == 11
    assert m["calibration"]["reprojection_error_px"] < 1.0
    est = np.array([-np.array(e["R"]).T @ np.array(e["t"]) for e in m["images"]])
    ref = np.array([gt[e["file"]].center for e in m["images"]])
    s, R, t = similarity_align(est, ref)
    rms = np.sqrt(np.mean(np.sum((s * est @ R.T + t - ref) ** 2, axis=1)))
    diameter = max(np.linalg.norm(a - b) for a in ref for b in ref)
    assert rms <= 0.005 * diameter, f"RMS centre error {rms / diameter:.3%} of the set's diameter"


@pytest.mark.slow
def test_fountain_mvs_densifies_ten_times_and_all_stages_are_timed(fountain_build: tuple[Path, dict]) -> None:
    out, m = fountain_build
    for e in m["images"]:
        assert e["n_samples_mvs"] >= 10 * e["n_samples_sfm"] > 0, e["file"]
    assert set(STAGE_TIMING_KEYS) <= set(m["timings"])
    assert all(v > 0 for k, v in m["timings"].items() if k in STAGE_TIMING_KEYS)


@pytest.mark.slow
def test_rerun_resumes_from_the_cache(fountain_build: tuple[Path, dict], tmp_path: Path) -> None:
    package, first = fountain_build
    out = tmp_path / "again"
    shutil.copytree(package, out)  # the shared package stays as it is
    assert main([str(dataset("fountain-P11") / "images"), str(out)]) == 0
    again = read_manifest(str(out / "manifest.json"))
    assert sum(again["timings"].values()) < 0.2 * sum(first["timings"].values())
    assert [e["n_samples_mvs"] for e in again["images"]] == [e["n_samples_mvs"] for e in first["images"]]
