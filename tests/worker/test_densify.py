"""densify: plane-sweep MVS against a synthetic textured plane with known depth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from proto.cameras import Camera
from worker.artifacts import Calibration, Ingested
from worker.stages import densify

W, H, F = 256, 192, 250.0
NORMAL, OFFSET = np.array([0.25, 0.0, 1.0]), 5.0  # plane n·X = d: slanted, ~5 m away


def render_plane(cam: Camera, texture: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) image of the textured plane seen by `cam`, and its true z-depth."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = cam.pixel_rays(np.column_stack([u.ravel(), v.ravel()]))
    c = cam.center
    lam = (OFFSET - NORMAL @ c) / (rays @ NORMAL)
    X = c + lam[:, None] * rays
    z = cam.world_to_camera(X)[:, 2].reshape(H, W)
    tex_h, tex_w = texture.shape[:2]
    mx = ((X[:, 0] + 3.0) / 6.0 * tex_w).reshape(H, W).astype(np.float32)
    my = ((X[:, 1] + 2.5) / 5.0 * tex_h).reshape(H, W).astype(np.float32)
    img = cv2.remap(texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return img, z.astype(np.float32)


def scene_inputs(cams: list[Camera], images: list[np.ndarray],
                 pts: np.ndarray) -> tuple[Ingested, Calibration]:
    """Ingest and calibration results for rendered views: the sparse cloud `pts` observed wherever a
    point projects inside a view."""
    obs = []
    for c in cams:
        uv, _ = c.project(pts)
        ok = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        obs.append((np.nonzero(ok)[0].astype(np.int64), uv[ok]))
    calib = Calibration(cameras=list(cams), points=pts, colors=np.zeros((len(pts), 3), np.uint8),
                        observations=obs)
    n = len(cams)
    ing = Ingested(names=[f"{i}.png" for i in range(n)], images=images,
                   original_paths=[""] * n, original_sizes=[(W, H)] * n)
    return ing, calib


def plane_scene(texture: np.ndarray, n_views: int = 5) -> tuple[Ingested, Calibration, list[np.ndarray]]:
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    cams = [Camera(K=K, R=np.eye(3), t=-np.array([x, 0.05 * x, 0.0]), width=W, height=H)
            for x in np.linspace(-0.6, 0.6, n_views)]
    images, depths = zip(*(render_plane(c, texture) for c in cams), strict=True)
    # sparse cloud: points on the plane, observed wherever they project inside a view
    rng = np.random.default_rng(0)
    xy = rng.uniform([-1.5, -1.0], [1.5, 1.0], (300, 2))
    pts = np.column_stack([xy, (OFFSET - NORMAL[0] * xy[:, 0]) / NORMAL[2]])
    ing, calib = scene_inputs(cams, list(images), pts)
    return ing, calib, list(depths)


def noise_texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.integers(0, 255, (400, 480, 3), dtype=np.uint8)
    return cv2.GaussianBlur(t, (0, 0), 1.2)


def run_all(config: densify.Config, ing: Ingested, calib: Calibration):
    parts = [densify.sweep_image(config, i, ing, calib) for i in range(len(ing.names))]
    return densify.merge_depths(config, parts, ing, calib)


def test_textured_plane_depth_is_accurate_and_dense() -> None:
    ing, calib, truth = plane_scene(noise_texture())
    out = run_all(densify.Config(), ing, calib)
    assert out.method == "plane_sweep"
    centre = out.depth[2]
    assert centre is not None and centre.shape == (H, W) and centre.dtype == np.float32
    valid = centre > 0
    assert valid.mean() > 0.5, f"only {valid.mean():.0%} of the centre view has depth"
    rel = np.abs(centre[valid] - truth[2][valid]) / truth[2][valid]
    assert np.median(rel) < 0.01
    assert (rel > 0.05).mean() < 0.02
    assert np.isfinite(centre).all()


def test_textureless_plane_stays_empty() -> None:
    flat = np.full((400, 480, 3), 120, np.uint8)
    ing, calib, _ = plane_scene(flat)
    out = run_all(densify.Config(), ing, calib)
    for d in out.depth:
        assert d is not None and (d > 0).mean() < 0.01


def test_unregistered_image_has_no_depth_and_others_still_work() -> None:
    ing, calib, truth = plane_scene(noise_texture(1))
    calib.cameras[0] = None
    out = run_all(densify.Config(), ing, calib)
    assert out.depth[0] is None
    assert out.depth[2] is not None and (out.depth[2] > 0).mean() > 0.4


def test_image_without_neighbours_gets_an_empty_map() -> None:
    ing, calib, _ = plane_scene(noise_texture(2), n_views=3)
    calib.observations = [(np.zeros(0, np.int64), np.zeros((0, 2)))] * 3
    part = densify.sweep_image(densify.Config(), 0, ing, calib)
    assert part is not None and not part.depth.any() and part.neighbors == []


def test_geometric_consistency_removes_unconfirmed_depth() -> None:
    ing, calib, _ = plane_scene(noise_texture(3))
    cfg = densify.Config()
    parts = [densify.sweep_image(cfg, i, ing, calib) for i in range(len(ing.names))]
    centre = parts[2]
    assert centre is not None
    before = (centre.depth > 0).sum()
    half = centre.depth.shape[1] // 2
    centre.depth[:, :half] *= 1.1  # left half: 10 % off, no neighbour agrees
    merged = densify.merge_depths(cfg, parts, ing, calib).depth[2]
    assert merged is not None
    half = merged.shape[1] // 2
    assert (merged[:, :half] > 0).mean() < 0.02
    assert (merged[:, half:] > 0).sum() > 0.3 * before


def test_neighbours_are_ranked_by_shared_points() -> None:
    _, calib, _ = plane_scene(noise_texture(), n_views=5)
    assert set(densify.select_neighbors(2, calib, 2, 5.0)) <= {1, 3, 0, 4}
    assert 2 not in densify.select_neighbors(2, calib, 4, 5.0)


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_top_k_mean_matches_sorting(n: int) -> None:
    rng = np.random.default_rng(n)
    v = rng.normal(size=(n, 7, 9)).astype(np.float32)
    expected = -np.sort(-v, axis=0)[:2].mean(0)
    assert np.allclose(densify.top_k_mean(v.copy(), 2), expected, atol=1e-6)


def test_plane_homography_agrees_with_projection() -> None:
    K = np.array([[F, 0, 127.5], [0, F, 95.5], [0, 0, 1]])
    ref = Camera(K=K, R=np.eye(3), t=np.zeros(3), width=W, height=H)
    R = np.asarray(cv2.Rodrigues(np.array([0.02, -0.1, 0.03]))[0], np.float64)
    src = Camera(K=K, R=R, t=np.array([-0.5, 0.1, 0.2]), width=W, height=H)
    uv = np.array([[10.0, 20.0], [200.0, 150.0], [128.0, 96.0]])
    X = ref.backproject(uv, np.full(3, 4.0))
    expected, _ = src.project(X)
    Hm = densify.plane_homography(ref, src, 4.0)
    p = np.column_stack([uv, np.ones(3)]) @ Hm.T
    assert np.allclose(p[:, :2] / p[:, 2:], expected, atol=1e-9)


@pytest.mark.slow
def test_synthetic_street_depth_matches_ground_truth(tmp_path) -> None:
    """Known cameras isolate MVS error: median relative error ≤ 2 %, > 10 % errors ≤ 3 % of samples,
    and trees (class 3) mostly left empty (≤ 20 % of their pixels)."""
    import json
    from pathlib import Path

    from PIL import Image

    from worker.artifacts import SOURCE_MVS
    from worker.build import BuildConfig, make_pipeline

    synth_cli = pytest.importorskip("cli.synth", reason="synthetic simulator not available")
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"preset": "street", "n_novel_on_path": 0, "novel_off_path": []}))
    scene = tmp_path / "street"
    assert synth_cli.main([str(spec), str(scene)]) == 0
    # One pycolmap thread: multi-threaded SIFT/matching is not deterministic (the triangulated points,
    # hence the sweep's depth range, vary from run to run), and this test must give the same answer.
    config = BuildConfig()
    config.set("calibrate.num_threads=1")
    pipe = make_pipeline(
        scene / "images", tmp_path / "out", scene / "cameras.json", config=config, until="depth_samples"
    )
    res = pipe.run(until="depth_samples")
    rel, tree_cover = [], []
    for i, name in enumerate(res["ingest"].names):
        stem = Path(name).stem
        gt = np.load(scene / "depth" / f"{stem}.npy")
        sem = np.asarray(Image.open(scene / "semantics" / f"{stem}.png"))
        s = res["depth_samples"].images[i]
        mvs = s.source == SOURCE_MVS
        x, y = np.rint(s.xy[mvs]).astype(int).T
        g = gt[y, x]
        ok = np.isfinite(g) & (g > 0)
        rel.append(np.abs(s.depth[mvs][ok] - g[ok]) / g[ok])
        dense = res["densify"].depth[i]
        tree = sem == 3
        if tree.any():
            tree_cover.append(((dense > 0) & tree).sum() / tree.sum())
    r = np.concatenate(rel)
    assert len(r) > 10_000
    assert np.median(r) <= 0.02
    assert (r > 0.10).mean() <= 0.03, f"{(r > 0.10).mean():.1%} of MVS samples are > 10 % off"
    assert tree_cover and max(tree_cover) <= 0.20


def street_scene(n_views: int = 5) -> tuple[Ingested, Calibration, list[np.ndarray]]:
    """Level cameras 1.6 m above a textured ground (y = 1.6, OpenCV axes: y down) with a textured wall
    at z = 8: the ground below the horizon is strongly slanted in every view."""
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    cams = [Camera(K=K, R=np.eye(3), t=-np.array([x, 0.0, 0.0]), width=W, height=H)
            for x in np.linspace(-0.6, 0.6, n_views)]
    tex = noise_texture(1)
    images, depths = [], []
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    for cam in cams:
        rays = cam.pixel_rays(np.column_stack([u.ravel(), v.ravel()]))
        c = cam.center
        with np.errstate(divide="ignore", invalid="ignore"):
            lam_g = np.where(rays[:, 1] > 1e-9, (1.6 - c[1]) / rays[:, 1], np.inf)
        lam_w = (8.0 - c[2]) / rays[:, 2]
        ground = lam_g < lam_w
        lam = np.where(ground, lam_g, lam_w)
        X = c + lam[:, None] * rays
        # ground texture over (x, z) at 40 texels/m, wall over (x, y) at 40 texels/m
        mx = np.where(ground, X[:, 0] * 40 + 240, X[:, 0] * 40 + 240).reshape(H, W).astype(np.float32)
        my = np.where(ground, X[:, 2] * 40, X[:, 1] * 40 + 200).reshape(H, W).astype(np.float32)
        img = cv2.remap(tex, mx % 480, my % 400, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        images.append(img)
        depths.append(cam.world_to_camera(X)[:, 2].reshape(H, W).astype(np.float32))
    rng = np.random.default_rng(0)  # sparse cloud: wall points only (SIFT finds few on the ground)
    pts = np.column_stack([rng.uniform(-3, 3, 300), rng.uniform(-2, 1.5, 300), np.full(300, 8.0)])
    pts = np.vstack([pts, [[0.0, 1.6, 3.5], [0.5, 1.6, 6.0]]])
    ing, calib = scene_inputs(cams, images, pts)
    return ing, calib, depths


@pytest.mark.slow
def test_ground_parallel_sweep_recovers_the_slanted_ground() -> None:
    """Fronto-parallel planes alone match little of a ground seen from standing height; sweeping planes
    parallel to the fitted ground covers most of it, accurately."""
    ing, calib, depths = street_scene()
    v = np.arange(H)[:, None] * np.ones(W)
    ground = (v > (H - 1) / 2 + F * 1.6 / 8.0 + 4) & (v < H - 8)  # below the wall's foot
    ground[:, :8] = ground[:, -8:] = False
    cover = {}
    for planes in (0, 32):
        out = run_all(densify.Config(ground_planes=planes, use_cuda=False), ing, calib)
        d, gt = out.depth[2], depths[2]
        m = ground & (d > 0)
        cover[planes] = m.sum() / ground.sum()
        if planes:
            rel = np.abs(d[m] - gt[m]) / gt[m]
            assert np.median(rel) < 0.01
            assert (rel > 0.1).mean() < 0.03
    assert cover[32] >= 0.3
    assert cover[32] >= 2 * cover[0], cover


def test_fit_ground_finds_the_floor_among_walls() -> None:
    rng = np.random.default_rng(3)
    floor = np.column_stack([rng.uniform(-3, 3, 400), np.full(400, 1.5), rng.uniform(3, 9, 400)])
    wall = np.column_stack([rng.uniform(-3, 3, 3000), rng.uniform(-8, 1.5, 3000), np.full(3000, 9.0)])
    side = np.column_stack([np.full(1000, 2.0), rng.uniform(-3, 1.5, 1000), rng.uniform(3, 9, 1000)])
    tilt = np.radians(2.0)  # cameras' up guess 2° off
    up = np.array([0.0, -np.cos(tilt), np.sin(tilt)])
    fit = densify.fit_ground(np.vstack([floor, wall, side]), up, 5.0, 100)
    assert fit is not None
    n, c = fit
    assert np.degrees(np.arccos(min(1.0, n @ np.array([0.0, 1.0, 0.0])))) < 0.5
    assert abs(c - 1.5) < 0.02


def test_depth_lookup_is_exact_on_a_slanted_plane() -> None:
    """Inverse depth is affine in the pixel coordinates on any plane: bilinear lookup in inverse depth
    reproduces it at sub-pixel positions, where nearest-pixel lookup is off by the per-pixel slant."""
    v, u = np.mgrid[0:50, 0:60].astype(np.float64)
    inv = 0.05 + 0.004 * v + 0.0005 * u  # depth changes ~5–8 % per row
    depth = (1 / inv).astype(np.float32)
    uv = np.array([[10.5, 20.5], [3.25, 40.75], [59.0, 49.0], [-3.0, 5.0]])
    got = densify.lookup_depth(depth, uv)
    want = 1 / (0.05 + 0.004 * uv[:, 1] + 0.0005 * uv[:, 0])
    assert np.allclose(got[:3], want[:3], rtol=1e-5)
    assert got[3] == 0
