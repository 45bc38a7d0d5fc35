"""Evaluation protocols: leave-one-out over the input photos, and held-out novel views with ground truth.

Leave-one-out: for each input photo i, render at camera i with photo i excluded
(`RenderRequest.exclude = {i}`) and compare with photo i. `strict` instead rebuilds the whole package
without photo i (so no reconstructed point, synthesized depth or proxy face comes from it) and renders
camera i — moved into the rebuilt reconstruction's frame by the similarity that aligns the camera
centres the two builds share.

Novel views (synthetic scenes): OUT/novel/{images, cameras.json} next to OUT/cameras.json (the capture
cameras in the same ground-truth frame). The novel cameras are mapped into the package's frame by the
similarity aligning the capture cameras' centres (ground truth → package; the identity when the package
was built with those cameras), rendered at the ground-truth size with nothing excluded, and grouped by
OUT/scene.json's view kind ("on_path", "off_path").

Scores: evaluation.metrics (PSNR/SSIM over all pixels and over covered pixels, coverage), and
psnr_common/ssim_common: every mode on the pixels that all compared modes covered in that view (the
same pixels for everyone, so quality is compared independently of coverage; common_fraction says how
many pixels that is).
Timing: `frame_ms_median_800x600` is the median total render time (the engine's timings_ms.total) at
800×600 over a few views, after one warm-up frame per mode; the report says which backend (and, for
modes that run CPU code on the GL backend, which implementation) produced it.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from evaluation.metrics import mean_scores, psnr, score_image, ssim
from proto.cameras import Camera, load_cameras_json
from proto.package import Package
from render.engine import Frame, Renderer, RenderRequest, create_renderer
from render.modes import check_modes

log = logging.getLogger(__name__)

SCORE_KEYS = (
    "psnr",
    "ssim",
    "psnr_covered",
    "ssim_covered",
    "coverage",
    "psnr_common",
    "ssim_common",
    "common_fraction",
)
TIMING_SIZE = (800, 600)


@dataclass
class View:
    """One evaluation view: where to render, what to compare with, which inputs to leave out."""

    name: str
    camera: Camera
    truth: NDArray[np.uint8]
    """(H, W, 3) RGB ground truth at the camera's size."""
    exclude: frozenset[int] = frozenset()
    kind: str = "leave_one_out"
    index: int = -1
    """Input image index for leave-one-out views; −1 for novel views."""
    detail: dict[str, Any] = field(default_factory=dict)
    """Copied into the view's report rows (e.g. a novel view's "offset" from the path, metres)."""


@dataclass
class EvalOptions:
    modes: tuple[str, ...] = ("ours", "ulr", "videomesh", "nearest")
    backend: str = "reference"
    timing_views: int = 3
    """Views timed at 800×600 per mode (0: no timing)."""
    max_side: int | None = None
    """Render and score at most this many pixels on the long side (None: the ground truth's size)."""
    images_dir: Path | None = None
    """Where to write side-by-side PNGs (ground truth | each mode) per view; None: none."""
    views: tuple[int, ...] | None = None
    """Evaluate only these view indices (None: all)."""


@dataclass
class EvalReport:
    rows: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, dict[str, Any]] = field(default_factory=dict)


# --- views -----------------------------------------------------------------------------------------


def leave_one_out_views(package: Package) -> list[View]:
    """One view per input photo: its own camera, itself as ground truth, itself excluded."""
    return [
        View(
            name=im.name,
            camera=im.camera,
            truth=np.asarray(im.photo),
            exclude=frozenset({i}),
            kind="leave_one_out",
            index=i,
        )
        for i, im in enumerate(package.images)
    ]


def gt_to_package_transform(
    package: Package, gt_cameras: dict[str, Camera]
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Similarity (s, R, t) with package_point ≈ s·R·gt_point + t, from the cameras both know (matched
    by file name). Needs ≥ 2 shared cameras at distinct positions; ValueError otherwise.

    Camera centres along a street are nearly collinear, which leaves the rotation about the path
    undetermined from centres alone (Umeyama), so R comes from the orientations: camera i gives
    R_i = R_pkg,iᵀ·R_gt,i, and R is their chordal mean (SVD projection of Σ R_i); s and t then follow
    from the centres by least squares."""
    pairs = [(gt_cameras[im.name], im.camera) for im in package.images if im.name in gt_cameras]
    if len(pairs) < 2:
        raise ValueError(
            f"only {len(pairs)} of the package's images have ground-truth cameras: cannot align "
            "the views (the ground-truth cameras.json must name the package's photos)"
        )
    M = sum(pk.R.T @ gt.R for gt, pk in pairs)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    a = np.array([R @ gt.center for gt, _ in pairs])
    b = np.array([pk.center for _, pk in pairs])
    da, db = a - a.mean(0), b - b.mean(0)
    denom = float((da**2).sum())
    if denom < 1e-18:
        raise ValueError("the shared cameras all sit at one position: the scale cannot be aligned")
    s = float((da * db).sum() / denom)
    t = b.mean(0) - s * a.mean(0)
    return s, R, t


def transform_camera(camera: Camera, s: float, R: NDArray[np.float64], t: NDArray[np.float64]) -> Camera:
    """`camera` expressed in the frame x' = s·R·x + t (same image, same intrinsics)."""
    R_new = camera.R @ R.T
    t_new = -R_new @ t + s * camera.t
    return Camera(K=camera.K, R=R_new, t=t_new, width=camera.width, height=camera.height)


def novel_views(package: Package, novel_dir: Path) -> list[View]:
    """Held-out views of a synthetic scene (novel_dir = OUT/novel), mapped into the package's frame."""
    novel_dir = Path(novel_dir)
    capture_json = novel_dir.parent / "cameras.json"
    if not (novel_dir / "cameras.json").is_file() or not capture_json.is_file():
        raise FileNotFoundError(
            f"{novel_dir}: expected novel/cameras.json and ../cameras.json (an `ibr synth` output folder)"
        )
    s, R, t = gt_to_package_transform(package, load_cameras_json(str(capture_json)))
    kinds: dict[str, str] = {}
    offsets: dict[str, Any] = {}
    scene_json = novel_dir.parent / "scene.json"
    if scene_json.is_file():
        doc = json.loads(scene_json.read_text(encoding="utf-8"))
        kinds = {v["file"]: str(v.get("kind", "novel")) for v in doc.get("novel_views", [])}
        offsets = {v["file"]: v["offset"] for v in doc.get("novel_views", []) if "offset" in v}
    views = []
    for name, cam in sorted(load_cameras_json(str(novel_dir / "cameras.json")).items()):
        truth = read_rgb(novel_dir / "images" / name)
        if truth.shape[:2] != (cam.height, cam.width):
            cam = cam.scaled(truth.shape[1], truth.shape[0])
        views.append(
            View(
                name=name,
                camera=transform_camera(cam, s, R, t),
                truth=truth,
                kind=kinds.get(name, "novel"),
                detail={"offset": offsets[name]} if name in offsets else {},
            )
        )
    return views


def read_rgb(path: Path) -> NDArray[np.uint8]:
    """An image file as (H, W, 3) RGB uint8; FileNotFoundError naming it when unreadable."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"{path}: missing or not an image")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def fit_view(view: View, max_side: int | None) -> View:
    """The view at most `max_side` pixels on its long side (camera scaled, ground truth area-resized)."""
    w, h = view.camera.width, view.camera.height
    if max_side is None or max(w, h) <= max_side:
        return view
    f = max_side / max(w, h)
    nw, nh = max(8, round(w * f)), max(8, round(h * f))
    truth = np.asarray(cv2.resize(view.truth, (nw, nh), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    return View(
        name=view.name,
        camera=view.camera.scaled(nw, nh),
        truth=truth,
        exclude=view.exclude,
        kind=view.kind,
        index=view.index,
        detail=view.detail,
    )


# --- running ---------------------------------------------------------------------------------------


def covered_mask(frame: Frame) -> tuple[NDArray[np.bool_], bool]:
    """The frame's covered-pixel mask and whether the renderer supplied it (else: every pixel)."""
    m = frame.stats.get("covered")
    h, w = frame.rgb.shape[:2]
    if isinstance(m, np.ndarray) and m.shape == (h, w):
        return m.astype(bool), True
    return np.ones((h, w), bool), False


def score_views(
    views: Iterable[View],
    modes: tuple[str, ...],
    renderer_for: Callable[[View], Renderer],
    options: EvalOptions,
) -> list[dict[str, Any]]:
    """Render every view in every mode and score it; one row per (view, mode)."""
    rows: list[dict[str, Any]] = []
    for view in views:
        view = fit_view(view, options.max_side)
        renderer = renderer_for(view)
        panels: list[tuple[str, NDArray[np.uint8]]] = [("ground truth", view.truth)]
        view_rows: list[dict[str, Any]] = []
        masks: list[NDArray[np.bool_]] = []
        for mode in modes:
            t0 = time.perf_counter()
            frame = renderer.render(RenderRequest(camera=view.camera, mode=mode, exclude=view.exclude))
            wall_ms = (time.perf_counter() - t0) * 1e3
            cov, has_mask = covered_mask(frame)
            scores = score_image(frame.rgb, view.truth, cov).as_dict()
            if not has_mask:  # the backend did not say what it covered: no covered-pixel scores
                scores.update(psnr_covered=float("nan"), ssim_covered=float("nan"), coverage=float("nan"))
            row: dict[str, Any] = {
                "view": view.name,
                "index": view.index,
                "kind": view.kind,
                **view.detail,
                "mode": mode,
                **scores,
                "frame_ms": round(wall_ms, 2),
                "covered_mask": has_mask,
                "cameras_used": [int(i) for i in frame.stats.get("cameras_used", [])],
            }
            if "error" in frame.stats:
                row["error"] = str(frame.stats["error"])
                log.warning("%s / %s: %s", view.name, mode, row["error"])
            view_rows.append(row)
            panels.append((mode, frame.rgb))
            if has_mask:
                masks.append(cov)
            log.info(
                "%s %-12s psnr %.2f ssim %.3f coverage %.3f (%.0f ms)",
                view.name,
                mode,
                scores["psnr"],
                scores["ssim"],
                scores["coverage"],
                wall_ms,
            )
        add_common_scores(view_rows, [p[1] for p in panels[1:]], view.truth, masks)
        rows += view_rows
        if options.images_dir is not None:
            write_side_by_side(Path(options.images_dir) / f"{view.kind}-{Path(view.name).stem}.png", panels)
    return rows


def add_common_scores(
    rows: list[dict[str, Any]],
    images: list[NDArray[np.uint8]],
    truth: NDArray[np.uint8],
    masks: list[NDArray[np.bool_]],
) -> None:
    """psnr_common / ssim_common: every mode scored on the pixels that all modes with a mask covered
    (the same pixels for everyone: compares quality independently of coverage)."""
    common = np.logical_and.reduce(masks) if masks else None
    for row, img in zip(rows, images, strict=True):
        if common is None or not common.any():
            row["psnr_common"] = row["ssim_common"] = float("nan")
        else:
            row["psnr_common"] = psnr(img, truth, common)
            row["ssim_common"] = ssim(img, truth, common)
        row["common_fraction"] = float(common.mean()) if common is not None else float("nan")


def time_modes(
    renderer: Renderer, views: list[View], modes: tuple[str, ...], backend: str, n_views: int
) -> dict[str, dict[str, Any]]:
    """Median total render time at 800×600 per mode (after one warm-up frame), and what produced it."""
    out: dict[str, dict[str, Any]] = {}
    if n_views <= 0 or not views:
        return out
    picks = [views[int(k)] for k in np.linspace(0, len(views) - 1, min(n_views, len(views))).round()]
    for mode in modes:
        times, impl = [], backend
        warm = picks[0]
        renderer.render(
            RenderRequest(camera=warm.camera.scaled(*TIMING_SIZE), mode=mode, exclude=warm.exclude)
        )
        for v in picks:
            frame = renderer.render(
                RenderRequest(camera=v.camera.scaled(*TIMING_SIZE), mode=mode, exclude=v.exclude)
            )
            times.append(float(frame.stats.get("timings_ms", {}).get("total", float("nan"))))
            impl = str(frame.stats.get("implementation", backend))
        out[mode] = {
            "frame_ms_median_800x600": float(np.nanmedian(times)) if times else float("nan"),
            "frame_ms_backend": backend if impl == backend else f"{backend} (runs the {impl} code)",
            "frame_ms_views": len(times),
        }
    return out


def group_key(row: dict[str, Any]) -> str:
    """The row's view kind, with the distance from the path for off-path views ("off_path 2.0 m")."""
    off = row.get("offset")
    if row["kind"] == "off_path" and off is not None:
        return f"off_path {float(np.linalg.norm(np.asarray(off, float))):.1f} m"
    return str(row["kind"])


def summarise(
    rows: list[dict[str, Any]], timings: dict[str, dict[str, Any]], modes: tuple[str, ...]
) -> dict[str, Any]:
    """`modes: {MODE: {scores…, frame_ms_median_800x600, …}}` (means over views) and `by_kind`."""
    summary: dict[str, Any] = {}
    for mode in modes:
        mrows = [r for r in rows if r["mode"] == mode]
        entry: dict[str, Any] = mean_scores(mrows, SCORE_KEYS)
        entry["n_views"] = len(mrows)
        entry["n_errors"] = sum(1 for r in mrows if "error" in r)
        entry.update(timings.get(mode, {"frame_ms_median_800x600": None}))
        summary[mode] = entry
    kinds = sorted({group_key(r) for r in rows})
    by_kind: dict[str, dict[str, Any]] = {}
    for k in kinds:
        by_kind[k] = {}
        for m in modes:
            sel = [r for r in rows if r["mode"] == m and group_key(r) == k]
            by_kind[k][m] = {**mean_scores(sel, SCORE_KEYS), "n_views": len(sel)}
    return {"modes": summary, "by_kind": by_kind}


def machine_info() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }


def evaluate_package(
    package: Package,
    options: EvalOptions,
    novel_dir: Path | None = None,
    strict_rebuild: Callable[[int], tuple[Package, Camera]] | None = None,
) -> dict[str, Any]:
    """Run the protocols on a loaded package and return the JSON-ready report.

    `novel_dir`: also score the held-out novel views there. `strict_rebuild(i)`: the package rebuilt
    without photo i and camera i in its frame (strict leave-one-out); None: exclusion at render time.
    """
    modes = tuple(options.modes)
    check_modes(modes, options.backend)  # an unknown mode is refused, not scored as a black frame
    renderer = create_renderer(package, backend=options.backend)
    loo = leave_one_out_views(package)
    if options.views is not None:
        loo = [v for v in loo if v.index in options.views]
    rows: list[dict[str, Any]] = []
    if strict_rebuild is None:
        rows += score_views(loo, modes, lambda v: renderer, options)
    else:
        for v in loo:
            pk, cam = strict_rebuild(v.index)
            sv = View(
                name=v.name,
                camera=cam,
                truth=v.truth,
                exclude=frozenset(),
                kind="leave_one_out_strict",
                index=v.index,
            )
            r = create_renderer(pk, backend=options.backend)
            rows += score_views([sv], modes, lambda _v, r=r: r, options)  # type: ignore[misc]
    novel: list[View] = []
    if novel_dir is not None:
        novel = novel_views(package, novel_dir)
        rows += score_views(novel, modes, lambda v: renderer, options)
    timings = time_modes(renderer, loo or novel, modes, options.backend, options.timing_views)
    report: dict[str, Any] = {
        "package": str(package.root),
        "backend": options.backend,
        "protocol": ("strict leave-one-out" if strict_rebuild else "leave-one-out (exclude at render time)")
        + (" + novel views" if novel_dir is not None else ""),
        "n_images": len(package.images),
        "machine": machine_info(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **summarise(rows, timings, modes),
        "rows": rows,
    }
    return report


def strict_rebuilder(
    photos: list[Path],
    work_dir: Path,
    full: Package,
    cameras_file: Path | None,
    build: Callable[[Path, Path, Path | None], Package],
) -> Callable[[int], tuple[Package, Camera]]:
    """A `strict_rebuild` for evaluate_package: `build(photos_dir, out_dir, cameras_file)` is run on a
    folder of links to every photo but the i-th; camera i is mapped into the rebuilt frame."""
    by_name = {p.name: p for p in photos}

    def rebuild(i: int) -> tuple[Package, Camera]:
        left_out = full.images[i].name
        src = Path(tempfile.mkdtemp(prefix=f"ibr-strict-{i:03d}-", dir=work_dir))
        try:
            for name, p in by_name.items():
                if name != left_out:
                    (src / name).symlink_to(p.resolve())
            pk = build(src, work_dir / f"without-{Path(left_out).stem}", cameras_file)
        finally:
            shutil.rmtree(src, ignore_errors=True)
        common = {im.name: im.camera for im in full.images if im.name != left_out}
        s, R, t = gt_to_package_transform(pk, common)
        return pk, transform_camera(full.images[i].camera, s, R, t)

    return rebuild


# --- figures ---------------------------------------------------------------------------------------


def write_side_by_side(path: Path, panels: list[tuple[str, NDArray[np.uint8]]]) -> None:
    """One PNG: the panels left to right, each labelled at the top-left."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tiles = []
    for label, img in panels:
        tile = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
        scale = max(0.4, tile.shape[0] / 600)
        # a thick dark outline, then the light text over it: readable on any background
        strokes = (((0, 0, 0), int(4 * scale) + 1), ((255, 255, 255), max(1, int(1.5 * scale))))
        for colour, thickness in strokes:
            cv2.putText(tile, label, (8, int(24 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale,
                        colour, thickness, cv2.LINE_AA)
        tiles.append(tile)
    cv2.imwrite(str(path), np.concatenate(tiles, axis=1))
