"""The `ibr` command: dispatches to one module per command in this package, imported on demand.

This package is the top of the layers (docs/architecture.md): a command module composes the library
packages and nothing imports it. Importing only the command that runs keeps `ibr inspect` free of
OpenGL and pycolmap start-up cost.
"""

from __future__ import annotations

import importlib
import os
import sys

# Before numpy loads: OpenBLAS's thread pool makes the many small (N,3)@(3,3) products of the build
# and the renderer ~30x slower on a loaded 2-core machine (measured in evaluation/); the heavy
# parallel parts (pycolmap, llvmpipe) have their own threads. Override by setting the variable.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# subcommand → (module, one-line help). Each module exposes `main(argv: list[str]) -> int`.
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("cli.synth", "render a synthetic street scene with ground truth"),
    "build": ("cli.build", "photos → packaged warp dataset"),
    "inspect": ("cli.inspect", "summarise (and verify) a packaged warp dataset"),
    "render": ("cli.render", "render a pose or a camera path offline (PNG or MP4)"),
    "eval": ("cli.eval", "leave-one-out evaluation of render modes"),
    "serve": ("cli.serve", "REST API + embedded queue consumer + render sessions"),
    "worker": ("cli.worker", "standalone queue consumer (Redis mode)"),
    "gc": ("cli.gc", "remove interrupted uploads, old build caches and orphans from storage"),
}


def _usage() -> str:
    lines = ["usage: ibr COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<8} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"ibr: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
