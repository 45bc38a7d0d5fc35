"""ingest: usable photos at working width; bad files rejected by name; too few → BuildError."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from worker.build import BuildError, run_build
from worker.stages import ingest


def png_with_header_size(width: int, height: int) -> bytes:
    """A valid-looking PNG whose IHDR claims (width, height) but carries almost no data."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + \
        chunk(b"IEND", b"")


def textured(w: int, h: int, seed: int = 0) -> Image.Image:
    rng = np.random.default_rng(seed)
    return Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8))


def make_bad_files(folder: Path) -> dict[str, str]:
    """The four bad inputs of the issue → expected reason fragment."""
    (folder / "notes.jpg").write_text("this is a text file, not a photo")
    buf = folder / "full.jpg"
    textured(400, 300, 5).save(buf, quality=90)
    data = buf.read_bytes()
    buf.unlink()
    (folder / "truncated.jpg").write_bytes(data[: len(data) // 2])
    Image.new("RGB", (1, 1), (255, 0, 0)).save(folder / "tiny.png")
    (folder / "bomb.png").write_bytes(png_with_header_size(30000, 30000))
    return {"notes.jpg": "not a JPEG or PNG", "truncated.jpg": "truncated", "tiny.png": "too small",
            "bomb.png": "too large"}


def test_bad_files_are_rejected_by_name_and_the_rest_go_on(tmp_path: Path,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    expected = make_bad_files(tmp_path)
    for i in range(3):
        textured(1000, 700, i).save(tmp_path / f"good{i}.jpg", quality=92)
    out = ingest.run(ingest.Config(), sorted(tmp_path.iterdir()))
    assert out.names == ["good0.jpg", "good1.jpg", "good2.jpg"]
    assert {r.file: r.reason for r in out.rejected}.keys() == expected.keys()
    for r in out.rejected:
        assert expected[r.file] in r.reason
        assert any(r.file in m for m in caplog.messages), f"no warning names {r.file}"
    assert all(im.shape == (538, 768, 3) and im.dtype == np.uint8 for im in out.images)
    assert out.original_sizes == [(1000, 700)] * 3
    assert out.original_paths[0] == str(tmp_path / "good0.jpg")


def test_exif_orientation_is_applied(tmp_path: Path) -> None:
    img = Image.new("RGB", (400, 300), (0, 0, 0))
    img.paste((255, 255, 255), (0, 0, 100, 300))  # white band on the left of the stored pixels
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90° clockwise to display
    for i in range(3):
        img.save(tmp_path / f"{i}.jpg", exif=exif.tobytes(), quality=95)
    out = ingest.run(ingest.Config(working_width=1000), sorted(tmp_path.iterdir()))
    im = out.images[0]
    assert im.shape == (400, 300, 3)  # portrait after orientation, not upscaled
    assert out.original_sizes[0] == (300, 400)
    assert im[:50, :, 0].mean() > 200 and im[-50:, :, 0].mean() < 50  # the band is now at the top


def test_resize_keeps_the_aspect_ratio_and_never_upscales(tmp_path: Path) -> None:
    textured(1536, 1024).save(tmp_path / "a.png")
    textured(600, 400).save(tmp_path / "b.png")
    textured(769, 300).save(tmp_path / "c.png")
    out = ingest.run(ingest.Config(), sorted(tmp_path.iterdir()))
    assert [im.shape[:2] for im in out.images] == [(512, 768), (400, 600), (300, 768)]


def test_too_few_usable_photos_fail_with_the_reasons(tmp_path: Path) -> None:
    make_bad_files(tmp_path)
    textured(800, 600).save(tmp_path / "good.jpg")
    with pytest.raises(BuildError, match=r"only 1 usable photo.*at least 3.*tiny\.png: image too small"):
        ingest.run(ingest.Config(), sorted(tmp_path.iterdir()))


def test_failed_build_leaves_only_its_log(tmp_path: Path) -> None:
    photos = tmp_path / "photos"
    photos.mkdir()
    make_bad_files(photos)
    out = tmp_path / "out"
    with pytest.raises(BuildError, match="usable photo"):
        run_build(photos, out)
    assert sorted(p.name for p in out.iterdir()) == ["build.log"]
    log = (out / "build.log").read_text()
    assert "rejected notes.jpg" in log and "build failed" in log
    assert sorted(p.name for p in photos.iterdir()) == ["bomb.png", "notes.jpg", "tiny.png", "truncated.jpg"]
