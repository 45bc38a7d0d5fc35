"""The synthetic street simulator: output layout, determinism, ground-truth consistency, switches."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli.synth import main as synth_main
from proto.cameras import Camera, load_cameras_json
from worker.synthetic import SceneOutput, SceneSpec, SpecError, load_preset, load_spec, render_scene
from worker.synthetic.scene import CLASS_CAR, CLASS_FACADE, CLASS_GROUND, CLASS_NONE, CLASS_POLE, CLASS_TREE

pytest_plugins = ["synthetic_fixtures"]

FOUNTAIN = (
    Path(__file__).resolve().parents[3] / ".." / "shared" / "datasets" / "fountain-P11" / "cameras.json"
)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_output_layout_and_cameras_json_round_trip(synthetic_tiny: SceneOutput) -> None:
    out = synthetic_tiny
    spec = load_preset("tiny")
    for vs, n in ((out.capture, spec.n_photos), (out.novel, spec.n_novel_on_path + len(spec.novel_off_path))):
        assert [p.name for p in vs.images] == [f"{i:04d}.jpg" for i in range(n)]
        cams = load_cameras_json(str(vs.cameras_json))
        assert list(cams) == [p.name for p in vs.images]
        for cam, want in zip(cams.values(), vs.cameras, strict=True):
            cam.validate()
            np.testing.assert_allclose(cam.K, want.K)
            np.testing.assert_allclose(cam.R, want.R)
            np.testing.assert_allclose(cam.t, want.t)
        for img, d, s in zip(vs.images, vs.depth, vs.semantics, strict=True):
            photo = cv2.imread(str(img))
            depth = np.load(d)
            sem = cv2.imread(str(s), cv2.IMREAD_UNCHANGED)
            assert photo.shape == (spec.height, spec.width, 3)
            assert depth.shape == sem.shape == (spec.height, spec.width)
            assert depth.dtype == np.float32 and sem.dtype == np.uint8
            assert np.all(np.isfinite(depth)) and depth.min() >= 0
    doc = json.loads(out.scene_json.read_text())
    assert doc["seed"] == 0 and doc["preset"] == "tiny"
    assert SceneSpec.from_dict(doc["spec"]) == spec


def test_cameras_json_has_the_real_datasets_format(synthetic_tiny: SceneOutput) -> None:
    if not FOUNTAIN.is_file():
        pytest.skip(f"real dataset cameras.json not found at {FOUNTAIN}")
    ours = json.loads(synthetic_tiny.capture.cameras_json.read_text())
    theirs = json.loads(FOUNTAIN.read_text())
    assert list(ours) == list(theirs)
    assert ours["convention"] == theirs["convention"]
    assert list(ours["images"][0]) == list(theirs["images"][0])


def test_same_seed_gives_identical_bytes_other_seed_differs(tmp_path: Path) -> None:
    spec = load_preset("tiny")
    a = render_scene(spec, tmp_path / "a", seed=3)
    b = render_scene(spec, tmp_path / "b", seed=3)
    c = render_scene(spec, tmp_path / "c", seed=4)
    fa, fb, fc = _files(a.out_dir), _files(b.out_dir), _files(c.out_dir)
    assert fa.keys() == fb.keys() and all(fa[k] == fb[k] for k in fa)
    assert fa["images/0000.jpg"] != fc["images/0000.jpg"]


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    m = cv2.remap(
        img.astype(np.float32), uv[:, 0:1].astype(np.float32), uv[:, 1:2].astype(np.float32), cv2.INTER_LINEAR
    )
    return m.reshape(len(uv), -1)


def test_ground_truth_reprojects_onto_the_same_colour(synthetic_plain: SceneOutput) -> None:
    """A façade pixel lifted with its GT depth and projected into the next GT view shows the same colour."""
    vs = synthetic_plain.capture
    diffs, visible_fraction = [], []
    for i in range(0, len(vs.images) - 1, 3):
        j = i + 1
        ci, cj = vs.cameras[i], vs.cameras[j]
        img_i, img_j = (cv2.imread(str(vs.images[k])).astype(np.float32) for k in (i, j))
        di, dj = np.load(vs.depth[i]), np.load(vs.depth[j])
        si = cv2.imread(str(vs.semantics[i]), cv2.IMREAD_UNCHANGED)
        vv, uu = np.mgrid[4 : ci.height - 4 : 3, 4 : ci.width - 4 : 3]
        keep = (si[vv, uu] == CLASS_FACADE) & (di[vv, uu] > 0)
        uv = np.column_stack([uu[keep], vv[keep]]).astype(np.float64)
        X = ci.backproject(uv, di[vv[keep], uu[keep]])
        uv_j, z_j = cj.project(X)
        inside = (
            (uv_j[:, 0] > 1) & (uv_j[:, 0] < cj.width - 2) & (uv_j[:, 1] > 1) & (uv_j[:, 1] < cj.height - 2)
        )
        uv_j, z_j, uv = uv_j[inside], z_j[inside], uv[inside]
        seen = np.abs(_bilinear(dj, uv_j)[:, 0] - z_j) < 0.01 * z_j
        visible_fraction.append(seen.mean())
        diffs.append(
            np.abs(_bilinear(img_j, uv_j[seen]) - img_i[uv[seen, 1].astype(int), uv[seen, 0].astype(int)])
        )
    assert min(visible_fraction) > 0.9  # street-plain has no occluders: nearly every façade pixel is seen
    d = np.concatenate(diffs)
    assert np.median(d) < 4.0, f"median colour difference {np.median(d):.2f} levels"
    assert np.percentile(d, 90) < 20.0


def test_depth_is_metric_z_of_the_ground_and_facade(synthetic_plain: SceneOutput) -> None:
    vs = synthetic_plain.capture
    spec = load_preset("street-plain")
    cam: Camera = vs.cameras[0]
    depth = np.load(vs.depth[0])
    sem = cv2.imread(str(vs.semantics[0]), cv2.IMREAD_UNCHANGED)
    vv, uu = np.nonzero(sem == CLASS_GROUND)
    X = cam.backproject(np.column_stack([uu, vv]), depth[vv, uu])
    assert np.percentile(np.abs(X[:, 2]), 99) < 0.02  # ground plane is z = 0
    vv, uu = np.nonzero(sem == CLASS_FACADE)
    X = cam.backproject(np.column_stack([uu, vv]), depth[vv, uu])
    front = X[:, 1]
    assert np.percentile(front, 1) > spec.facade_distance - 0.02
    assert np.median(front) < spec.facade_distance + spec.max_setback + 0.02


def _classes(vs) -> set[int]:  # type: ignore[no-untyped-def]
    return set().union(*(np.unique(cv2.imread(str(p), cv2.IMREAD_UNCHANGED)).tolist() for p in vs.semantics))


def test_plain_scene_draws_only_facade_and_ground(synthetic_plain: SceneOutput) -> None:
    for vs in (synthetic_plain.capture, synthetic_plain.novel):
        assert _classes(vs) == {CLASS_FACADE, CLASS_GROUND}


@pytest.mark.slow
def test_street_has_occluders_and_vegetation_but_no_sky(synthetic_street: SceneOutput) -> None:
    classes = _classes(synthetic_street.capture)
    assert {CLASS_FACADE, CLASS_GROUND, CLASS_TREE, CLASS_CAR, CLASS_POLE} <= classes
    assert CLASS_NONE not in classes | _classes(synthetic_street.novel)  # nothing undrawn, even off-path


@pytest.mark.slow
def test_street_ground_truth_is_consistent_through_occluders(synthetic_street: SceneOutput) -> None:
    """With cars, poles and trees: façade points hidden in the other view are exactly those whose GT depth
    there is nearer than the point; the visible ones keep their colour up to noise and exposure gain."""
    vs = synthetic_street.capture
    occluded_fractions, diffs = [], []
    for i in (2, 6):
        ci, cj = vs.cameras[i], vs.cameras[i + 1]
        img_i, img_j = (cv2.imread(str(vs.images[k])).astype(np.float32) for k in (i, i + 1))
        di, dj = np.load(vs.depth[i]), np.load(vs.depth[i + 1])
        si = cv2.imread(str(vs.semantics[i]), cv2.IMREAD_UNCHANGED)
        vv, uu = np.mgrid[4 : ci.height - 4 : 3, 4 : ci.width - 4 : 3]
        keep = si[vv, uu] == CLASS_FACADE
        uv = np.column_stack([uu[keep], vv[keep]]).astype(np.float64)
        uv_j, z_j = cj.project(ci.backproject(uv, di[vv[keep], uu[keep]]))
        w, h = cj.width, cj.height
        inside = (uv_j[:, 0] > 1) & (uv_j[:, 0] < w - 2) & (uv_j[:, 1] > 1) & (uv_j[:, 1] < h - 2)
        uv, uv_j, z_j = uv[inside], uv_j[inside], z_j[inside]
        near = np.rint(uv_j).astype(int)
        d_there = dj[near[:, 1], near[:, 0]]
        occluded = d_there < 0.9 * z_j
        occluded_fractions.append(occluded.mean())
        seen = np.abs(_bilinear(dj, uv_j)[:, 0] - z_j) < 0.01 * z_j
        a = _bilinear(img_j, uv_j[seen])
        b = img_i[uv[seen, 1].astype(int), uv[seen, 0].astype(int)]
        gain = np.median(a.sum(1)) / max(np.median(b.sum(1)), 1e-6)
        diffs.append(np.abs(a - gain * b))
    assert min(occluded_fractions) > 0.05  # the occluders really hide façade parts between views
    d = np.concatenate(diffs)
    assert np.median(d) < 6.0, f"median colour difference {np.median(d):.2f} levels"


@pytest.mark.slow
def test_sky_only_where_asked_and_depth_zero_there(synthetic_sky: SceneOutput) -> None:
    vs = synthetic_sky.capture
    sky_rows = []
    for d, s in zip(vs.depth, vs.semantics, strict=True):
        depth, sem = np.load(d), cv2.imread(str(s), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(depth == 0, sem == CLASS_NONE)
        sky_rows.append(np.nonzero((sem == CLASS_NONE).any(axis=1))[0])
    assert all(len(r) > 0 and r.min() == 0 for r in sky_rows)  # sky at the top of every photo
    img = cv2.imread(str(vs.images[0]))
    sem = cv2.imread(str(vs.semantics[0]), cv2.IMREAD_UNCHANGED)
    assert img[sem == CLASS_NONE][:, 0].mean() > img[sem == CLASS_NONE][:, 2].mean()  # BGR: blue-ish sky


def test_novel_views_lie_on_and_off_the_capture_path(synthetic_tiny: SceneOutput) -> None:
    doc = json.loads(synthetic_tiny.scene_json.read_text())
    kinds = [v["kind"] for v in doc["novel_views"]]
    assert "on_path" in kinds and "off_path" in kinds
    for cam, info in zip(synthetic_tiny.novel.cameras, doc["novel_views"], strict=True):
        offset = np.linalg.norm(info["offset"])
        assert abs(cam.center[1] - info["offset"][1]) < 1e-9
        assert (offset == 0) == (info["kind"] == "on_path")
        if info["kind"] == "off_path":
            assert 1.0 <= offset <= 3.0


def test_spec_file_with_preset_base_and_bad_fields(tmp_path: Path) -> None:
    good = tmp_path / "spec.json"
    good.write_text(json.dumps({"preset": "tiny", "n_photos": 3, "noise": True}))
    spec, base = load_spec(good)
    assert base == "tiny" and spec.n_photos == 3 and spec.noise and spec.width == 384
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"n_fotos": 3}))
    with pytest.raises(SpecError, match="n_fotos"):
        load_spec(bad)
    with pytest.raises(SpecError, match="preset"):
        load_spec("no-such-preset")
    with pytest.raises(SpecError, match="baseline"):
        SceneSpec.from_dict({"baseline": -1.0})


def test_cli_renders_a_preset_and_rejects_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"preset": "tiny", "n_photos": 2, "n_novel_on_path": 1, "novel_off_path": []}))
    assert synth_main([str(spec), str(tmp_path / "out"), "--seed", "5"]) == 0
    assert len(list((tmp_path / "out" / "images").glob("*.jpg"))) == 2
    assert synth_main(["nope", str(tmp_path / "x")]) == 2
    assert "neither a preset" in capsys.readouterr().err
    (tmp_path / "other" / "images").mkdir(parents=True)
    assert synth_main(["tiny", str(tmp_path / "other")]) == 2  # refuses to clobber a non-synthetic folder


def test_tiny_is_reconstructable_by_pycolmap(synthetic_tiny: SceneOutput, tmp_path: Path) -> None:
    """The fast-test preset must still work with real SfM: ≥ 5 of its 6 photos register."""
    pycolmap = pytest.importorskip("pycolmap")
    db = tmp_path / "db.db"
    images = synthetic_tiny.images_dir
    pycolmap.extract_features(db, images)
    pycolmap.match_exhaustive(db)
    maps = pycolmap.incremental_mapping(db, images, tmp_path)
    assert maps, "pycolmap found no reconstruction"
    assert max(m.num_reg_images() for m in maps.values()) >= 5


def test_noise_and_exposure_switch_only_the_capture_photos(tmp_path: Path) -> None:
    base = SceneSpec.from_dict({"n_photos": 3}, base=load_preset("tiny"))
    clean = render_scene(base, tmp_path / "clean")
    spec = SceneSpec.from_dict({"noise": True, "noise_sigma": 3.0, "exposure": True}, base=base)
    noisy = render_scene(spec, tmp_path / "noisy")
    for a, b in zip(clean.novel.images, noisy.novel.images, strict=True):
        assert a.read_bytes() == b.read_bytes()  # novel views are clean references either way
    gains, residuals = [], []
    for a, b in zip(clean.capture.images, noisy.capture.images, strict=True):
        ia, ib = (cv2.imread(str(p)).astype(np.float64) for p in (a, b))
        mid = (ia > 20) & (ia < 200)  # away from clipping
        gain = np.median(ib[mid] / ia[mid])
        gains.append(gain)
        residuals.append(np.std((ib - gain * ia)[mid]))
    assert all(abs(np.log(g)) <= spec.exposure_range + 0.02 for g in gains)
    assert max(abs(np.log(g)) for g in gains) > 0.01  # the exposure really changes between photos
    assert all(2.0 < r < 5.0 for r in residuals), residuals  # ≈ σ = 3 levels (plus JPEG)
