"""`ibr eval DATASET_DIR [--modes ours,ulr,videomesh,nearest] [--json FILE] [--strict] [--backend B] ...`

DATASET_DIR is either
- a packaged dataset (a folder with manifest.json and its package, as `ibr build` writes), or
- a photo set: a folder with images/ (and optionally cameras.json and novel/, as in
  ../shared/datasets/NAME or an `ibr synth` output), or a plain folder of photos. It is built first
  with `ibr build` into --work (default: $TMPDIR/ibr-eval/NAME; a rerun reuses the build's cache);
  --known-cameras builds with DATASET_DIR/cameras.json instead of structure from motion.

Protocols: leave-one-out over the photos (always), and held-out novel views when DATASET_DIR/novel
exists or --novel DIR is given (synthetic scenes). --strict rebuilds the package without each photo
(needs the photos: a photo-set DATASET_DIR or --photos). Output: a table on stdout and, with --json,
the report `{modes: {MODE: {psnr, ssim, psnr_covered, ssim_covered, coverage,
frame_ms_median_800x600, frame_ms_backend, ...}}, by_kind: {...}, rows: [...]}`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

from evaluation.leave_one_out import EvalOptions, evaluate_package, strict_rebuilder
from proto.manifest import write_json_atomic
from proto.package import Package, PackageError, read_package
from render.modes import UnknownModeError, check_modes
from worker.build import run_build

log = logging.getLogger(__name__)

DEFAULT_MODES = "ours,ulr,videomesh,nearest"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ibr eval",
        description="Leave-one-out (and novel-view) evaluation of "
        "render modes: PSNR/SSIM over all and over covered pixels, coverage, frame time.",
    )
    p.add_argument("dataset", type=Path, metavar="DATASET_DIR", help="a packaged dataset or a photo set")
    p.add_argument(
        "--modes", default=DEFAULT_MODES, help=f"comma-separated render modes (default {DEFAULT_MODES})"
    )
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the full report here")
    p.add_argument("--strict", action="store_true", help="rebuild the package without each photo")
    p.add_argument("--backend", default="reference", choices=("reference", "gl"), help="render backend")
    p.add_argument(
        "--novel",
        type=Path,
        default=None,
        metavar="DIR",
        help="held-out views (OUT/novel of `ibr synth`; default DATASET_DIR/novel when present)",
    )
    p.add_argument(
        "--photos", type=Path, default=None, help="the photos of a packaged DATASET_DIR (for --strict)"
    )
    p.add_argument("--work", type=Path, default=None, help="build folder for photo sets")
    p.add_argument(
        "--known-cameras",
        action="store_true",
        help="build with DATASET_DIR/cameras.json (ground-truth poses) instead of SfM",
    )
    p.add_argument(
        "--images",
        type=Path,
        default=None,
        metavar="DIR",
        help="write side-by-side PNGs (ground truth | each mode) per view here",
    )
    p.add_argument("--views", default=None, help="comma-separated photo indices to evaluate (default: all)")
    p.add_argument("--max-side", type=int, default=None, help="render/score at most this long side (pixels)")
    p.add_argument("--timing-views", type=int, default=3, help="views timed at 800×600 per mode (0: none)")
    p.add_argument("-v", "--verbose", action="store_true", help="log per-view scores")
    return p


def _is_package(path: Path) -> bool:
    m = path / "manifest.json"
    if not m.is_file():
        return False
    try:
        return "package" in json.loads(m.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return False


def photo_folder(dataset: Path) -> Path:
    """The folder holding the photos of a photo set (DATASET_DIR/images or DATASET_DIR itself)."""
    return dataset / "images" if (dataset / "images").is_dir() else dataset


def build_package(photos: Path, out_dir: Path, cameras: Path | None) -> Package:
    """`ibr build photos out_dir [--cameras cameras]` and load the result."""
    log.info("building %s → %s", photos, out_dir)
    run_build(photos, out_dir, cameras_file=cameras)
    return read_package(out_dir)


def format_table(report: dict[str, Any]) -> str:
    """The per-mode means as a fixed-width table."""
    lines = [
        f"{'mode':<14}{'PSNR':>8}{'SSIM':>8}{'PSNR cov':>10}{'SSIM cov':>10}{'coverage':>10}"
        f"{'ms@800x600':>12}"
    ]

    def f(x: Any, w: int, d: int) -> str:
        return f"{x:>{w}.{d}f}" if isinstance(x, (int, float)) and math.isfinite(x) else f"{'—':>{w}}"

    for mode, m in report["modes"].items():
        lines.append(
            f"{mode:<14}{f(m['psnr'], 8, 2)}{f(m['ssim'], 8, 4)}{f(m['psnr_covered'], 10, 2)}"
            f"{f(m['ssim_covered'], 10, 4)}{f(m['coverage'], 10, 3)}"
            f"{f(m.get('frame_ms_median_800x600'), 12, 0)}"
        )
    for kind, modes in report.get("by_kind", {}).items():
        if len(report.get("by_kind", {})) < 2:
            break
        lines.append(f"-- {kind}")
        for mode, m in modes.items():
            lines.append(
                f"{mode:<14}{f(m['psnr'], 8, 2)}{f(m['ssim'], 8, 4)}{f(m['psnr_covered'], 10, 2)}"
                f"{f(m['ssim_covered'], 10, 4)}{f(m['coverage'], 10, 3)}"
            )
    return "\n".join(lines)


def jsonable(x: Any) -> Any:
    """Report → strict JSON values: NaN/inf become null, numpy scalars plain numbers."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    if not modes:
        print("ibr eval: --modes is empty", file=sys.stderr)
        return 2
    try:
        check_modes(modes, args.backend)
    except UnknownModeError as e:
        print(f"ibr eval: --modes: {e}", file=sys.stderr)
        return 2
    dataset: Path = args.dataset
    if not dataset.is_dir():
        print(f"ibr eval: {dataset}: no such folder", file=sys.stderr)
        return 2
    cameras = dataset / "cameras.json" if args.known_cameras else None
    if cameras is not None and not cameras.is_file():
        print(f"ibr eval: --known-cameras: {cameras} does not exist", file=sys.stderr)
        return 2
    work = args.work or Path(tempfile.gettempdir()) / "ibr-eval" / dataset.resolve().name
    try:
        if _is_package(dataset):
            package = read_package(dataset)
            photos_dir = args.photos
        else:
            photos_dir = photo_folder(dataset)
            package = build_package(photos_dir, work / "full", cameras)
    except (PackageError, ValueError, OSError) as e:
        print(f"ibr eval: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # a BuildError (or any build failure) is reported, not raised
        print(f"ibr eval: building {dataset} failed: {e}", file=sys.stderr)
        return 1
    novel = args.novel
    if novel is None and (dataset / "novel" / "cameras.json").is_file():
        novel = dataset / "novel"
    options = EvalOptions(
        modes=modes,
        backend=args.backend,
        timing_views=args.timing_views,
        max_side=args.max_side,
        images_dir=args.images,
        views=tuple(int(v) for v in args.views.split(",")) if args.views else None,
    )
    rebuild = None
    if args.strict:
        if photos_dir is None:
            print(
                "ibr eval: --strict on a packaged dataset needs --photos DIR (the photos it was built from)",
                file=sys.stderr,
            )
            return 2
        photos = sorted(p for p in Path(photos_dir).iterdir() if p.is_file() and not p.name.startswith("."))
        (work / "strict").mkdir(parents=True, exist_ok=True)
        rebuild = strict_rebuilder(photos, work / "strict", package, cameras, build_package)
    try:
        report = evaluate_package(package, options, novel_dir=novel, strict_rebuild=rebuild)
    except (ValueError, FileNotFoundError) as e:
        print(f"ibr eval: {e}", file=sys.stderr)
        return 1
    report["dataset"] = str(dataset)
    report["command"] = "ibr eval " + " ".join(argv)
    print(format_table(report))
    if args.json is not None:
        write_json_atomic(jsonable(report), str(args.json))
        print(f"report → {args.json}")
    return 0
