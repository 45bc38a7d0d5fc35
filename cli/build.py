"""`ibr build PHOTOS_DIR OUT_DIR [--cameras FILE] [--until STAGE] [--set stage.field=value ...]`.

Progress goes to stderr, one bar per stage; a BuildError ends with a one-line message and exit 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TextIO

from worker.build import STAGE_ORDER, BuildConfig, BuildError, run_build

BAR_WIDTH = 30


class ProgressBars:
    """Draws `stage [#####-----]  50%` on a stream, one line per stage (rewritten in place on a tty)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.current: str | None = None
        self.started = 0.0
        self.last_frac = -1.0
        self.done: set[str] = set()

    def __call__(self, name: str, frac: float) -> None:
        if name in self.done:
            return
        if name != self.current:
            self.finish()
            self.current, self.started, self.last_frac = name, time.perf_counter(), -1.0
        if not self.tty and frac < 1.0 and frac - self.last_frac < 0.25:
            return  # on a log file: a few lines per stage, not one per image
        self.last_frac = frac
        filled = int(round(BAR_WIDTH * frac))
        line = f"{name:<15} [{'#' * filled}{'-' * (BAR_WIDTH - filled)}] {100 * frac:3.0f}%"
        if frac >= 1.0:
            line += f"  {time.perf_counter() - self.started:6.1f} s"
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()
        if frac >= 1.0:
            if self.tty:
                self.stream.write("\n")
            self.done.add(name)
            self.current = None

    def finish(self) -> None:
        if self.current is not None and self.tty:
            self.stream.write("\n")
        self.current = None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ibr build", description="photos → packaged warp dataset")
    p.add_argument("photos_dir", type=Path, help="folder of JPEG/PNG photos")
    p.add_argument("out_dir", type=Path, help="output folder (manifest.json, package, cache/, build.log)")
    p.add_argument("--cameras", type=Path, default=None,
                   help="known cameras: a cameras.json or a COLMAP model folder (skips pose estimation)")
    p.add_argument("--until", choices=STAGE_ORDER, default=None, help="stop after this stage")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                   help="override a stage option (repeatable), e.g. --set densify.num_planes=64")
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    config = BuildConfig()
    try:
        for s in args.sets:
            config.set(s)
    except (ValueError, TypeError) as e:
        print(f"ibr build: {e}", file=sys.stderr)
        return 2
    if args.cameras is not None and not args.cameras.exists():
        print(f"ibr build: --cameras {args.cameras}: no such file or folder", file=sys.stderr)
        return 2
    bars = ProgressBars(sys.stderr)
    try:
        manifest = run_build(args.photos_dir, args.out_dir, args.cameras, config, args.until, bars)
    except BuildError as e:
        bars.finish()
        print(f"ibr build: error: {e}", file=sys.stderr)
        return 1
    bars.finish()
    n_reg = sum(1 for im in manifest["images"] if im["registered"])
    total = sum(manifest["timings"].values())
    print(f"ibr build: {args.out_dir / 'manifest.json'}: {n_reg}/{len(manifest['images'])} images "
          f"registered, {len(manifest.get('rejected', []))} rejected, {total:.1f} s", file=sys.stderr)
    return 0
