"""Leave-one-out and novel-view evaluation on the render tests' synthetic package (with real warp
operators and synthesized samples) and on the analytic façade scene."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from planar_scene import camera_at, render_truth
from planar_scene import make_package as make_facade

from evaluation.leave_one_out import (
    EvalOptions,
    evaluate_package,
    gt_to_package_transform,
    leave_one_out_views,
    novel_views,
    time_modes,
    transform_camera,
)
from proto.cameras import Camera
from render.engine import create_renderer
from render.modes import UnknownModeError
from tests.render.synthetic_scene import BG_HALF, BG_Z, FG_HALF, FG_Z
from tests.render.synthetic_scene import make_package as make_two_planes

MODES = ("ours", "ours-nosynth", "ulr", "videomesh", "nearest")


def _rectangle(cx: float, cy: float, hx: float, hy: float, z: float, base: int):
    V = np.array([[cx - hx, cy - hy, z], [cx + hx, cy - hy, z], [cx + hx, cy + hy, z], [cx - hx, cy + hy, z]])
    return V, np.array([[0, 1, 2], [0, 2, 3]]) + base


@pytest.fixture(scope="module")
def two_planes():
    pk = make_two_planes(width=80, height=60)
    v1, f1 = _rectangle(0, 0, *BG_HALF, BG_Z, 0)
    v2, f2 = _rectangle(0, 0, *FG_HALF, FG_Z, 4)
    pk.extras = {
        "proxy_vertices": np.concatenate([v1, v2]).astype(np.float32),
        "proxy_faces": np.concatenate([f1, f2]).astype(np.int32),
    }
    return pk


@pytest.fixture(scope="module")
def report(two_planes):
    return evaluate_package(two_planes, EvalOptions(modes=MODES, timing_views=0, views=(1, 2, 3)))


def test_report_scores_every_mode_on_the_held_out_views(report):
    assert set(report["modes"]) == set(MODES)
    for mode, m in report["modes"].items():
        assert m["n_views"] == 3 and m["n_errors"] == 0, mode
        for key in ("ssim", "ssim_covered", "ssim_common"):
            assert 0 < m[key] <= 1, (mode, key, m[key])
        assert 0 < m["coverage"] <= 1 and 20 < m["psnr"] < 60, (mode, m)
    # every mode, every held-out view, once: the views asked for, each scored against its own photo
    rows = sorted((r["mode"], r["index"], r["view"]) for r in report["rows"])
    assert rows == sorted((mode, i, f"img{i:02d}.png") for mode in MODES for i in (1, 2, 3))


def test_ours_beats_the_nearest_photo_on_the_held_out_views(report):
    """Measured on this scene (reference backend): ours 36.0 dB / SSIM 0.994, nearest 33.4 dB / 0.988
    (mean of views 1-3). The floors leave 3 dB and 0.02 of margin; ours above nearest is the method's
    claim, by 2.6 dB here."""
    ours, nearest = report["modes"]["ours"], report["modes"]["nearest"]
    assert ours["psnr"] > 33.0 and ours["ssim"] > 0.97, ours
    assert ours["psnr"] > nearest["psnr"] and ours["ssim"] > nearest["ssim"], (ours, nearest)


def test_frame_time_is_measured_at_800x600_and_names_the_backend(two_planes):
    renderer = create_renderer(two_planes, backend="reference")
    out = time_modes(renderer, leave_one_out_views(two_planes), ("nearest",), "reference", n_views=2)
    assert out["nearest"]["frame_ms_median_800x600"] > 0
    assert out["nearest"]["frame_ms_views"] == 2
    assert out["nearest"]["frame_ms_backend"] == "reference"


def test_common_pixel_scores_use_the_same_pixels_for_every_mode(report):
    for view in {r["view"] for r in report["rows"]}:
        rows = [r for r in report["rows"] if r["view"] == view]
        fractions = {round(r["common_fraction"], 9) for r in rows}
        assert len(fractions) == 1 and 0 < fractions.pop() <= min(r["coverage"] for r in rows)
        assert all(np.isfinite(r["ssim_common"]) for r in rows)


def test_leave_one_out_really_leaves_the_photo_out(report):
    for row in report["rows"]:
        assert row["index"] not in row["cameras_used"]
        # a renderer that used photo i itself would reproduce it almost exactly
        assert row["psnr"] < 60


def test_ours_covers_the_interior_views_and_scores_well(report):
    ours = report["modes"]["ours"]
    assert ours["coverage"] > 0.8
    assert ours["ssim"] > 0.6
    # ours-nosynth drops the synthesized superpixels: it covers less
    assert report["modes"]["ours-nosynth"]["coverage"] <= ours["coverage"] + 1e-9


def _write_novel(tmp_path: Path, cams: dict[str, Camera], capture: dict[str, Camera]) -> Path:
    out = tmp_path / "scene"
    (out / "novel" / "images").mkdir(parents=True)
    for name, cam in cams.items():
        img, _ = render_truth(cam)
        cv2.imwrite(str(out / "novel" / "images" / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))

    def doc(cs):
        return {"images": [{"file": n, **c.to_dict()} for n, c in cs.items()]}

    (out / "novel" / "cameras.json").write_text(json.dumps(doc(cams)))
    (out / "cameras.json").write_text(json.dumps(doc(capture)))
    (out / "scene.json").write_text(
        json.dumps(
            {
                "novel_views": [
                    {"file": "0000.png", "kind": "on_path"},
                    {"file": "0001.png", "kind": "off_path"},
                ]
            }
        )
    )
    return out / "novel"


def test_novel_views_are_mapped_into_a_package_built_in_another_frame(tmp_path):
    # the package lives in a frame scaled ×2, rotated and shifted from the ground truth's
    s, ang = 2.0, 0.3
    R = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    t = np.array([1.0, -2.0, 0.5])
    pk = make_facade(with_proxy=False)
    capture = {im.name: im.camera for im in pk.images}
    for im in pk.images:
        im.camera = transform_camera(im.camera, s, R, t)
    novel = _write_novel(tmp_path, {"0000.png": camera_at(0.25), "0001.png": camera_at(0.1)}, capture)
    views = novel_views(pk, novel)
    assert [v.kind for v in views] == ["on_path", "off_path"]
    X = np.array([[0.3, -0.2, 5.0], [-1.0, 0.5, 5.0]])
    uv_gt, _ = camera_at(0.25).project(X)
    uv_pk, _ = views[0].camera.project(s * X @ R.T + t)
    np.testing.assert_allclose(uv_pk, uv_gt, atol=1e-6)


def test_novel_view_report_groups_by_kind(tmp_path):
    pk = make_facade()
    capture = {im.name: im.camera for im in pk.images}
    novel = _write_novel(tmp_path, {"0000.png": camera_at(0.25), "0001.png": camera_at(0.1)}, capture)
    rep = evaluate_package(pk, EvalOptions(modes=("nearest",), timing_views=0, views=()), novel_dir=novel)
    assert set(rep["by_kind"]) == {"on_path", "off_path"}
    assert rep["modes"]["nearest"]["psnr_covered"] > 35


def test_alignment_of_collinear_cameras_recovers_the_roll_about_the_path():
    # rotation about the x axis (the capture path): invisible to a centres-only (Umeyama) alignment
    ang = 0.7
    R = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    pk = make_facade(with_proxy=False)
    gt = {im.name: im.camera for im in pk.images}
    for im in pk.images:
        im.camera = transform_camera(im.camera, 0.5, R, np.array([0.0, 3.0, 1.0]))
    s, R_est, t = gt_to_package_transform(pk, gt)
    assert s == pytest.approx(0.5)
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    np.testing.assert_allclose(t, [0.0, 3.0, 1.0], atol=1e-9)


def test_evaluate_package_refuses_an_unknown_mode(two_planes):
    with pytest.raises(UnknownModeError, match="unknown mode 'global'.*known"):
        evaluate_package(two_planes, EvalOptions(modes=("ours", "global"), timing_views=0, views=(1,)))
