"""`ibr synth SPEC_OR_PRESET OUT [--seed N]`: render a synthetic street scene with ground truth."""

from __future__ import annotations

import argparse
import logging
import sys

from worker.synthetic.presets import PRESETS, load_spec
from worker.synthetic.simulate import render_scene
from worker.synthetic.spec import SpecError


def main(argv: list[str]) -> int:
    """Entry point of `ibr synth`; returns the process exit status."""
    parser = argparse.ArgumentParser(
        prog="ibr synth",
        description="Render a procedural street (photos, cameras.json, depth, semantics, novel views). "
        "Layout: docs/synthetic-scenes.md.",
    )
    parser.add_argument(
        "spec",
        metavar="SPEC_OR_PRESET",
        help=f"a preset ({', '.join(PRESETS)}) or a JSON file of spec fields "
        '(optionally with "preset": NAME as the base)',
    )
    parser.add_argument(
        "out", metavar="OUT", help="output folder (created; a previous synthetic scene is replaced)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0); same seed → same bytes")
    parser.add_argument("-v", "--verbose", action="store_true", help="log timings")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    try:
        spec, preset = load_spec(args.spec)
        result = render_scene(spec, args.out, seed=args.seed, preset=preset)
    except (SpecError, FileExistsError, RuntimeError) as e:
        print(f"ibr synth: {e}", file=sys.stderr)
        return 2
    t = result.timings
    print(
        f"{args.out}: {len(result.capture.images)} photos + {len(result.novel.images)} novel views "
        f"in {t['total']:.2f} s (build {t['build']:.2f} s, render {t['render']:.2f} s)"
    )
    return 0
