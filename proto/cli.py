"""The `ibr` command: dispatches to each package's own CLI module, imported lazily.

Lazy imports keep `ibr inspect` free of OpenGL and pycolmap start-up cost.
"""

from __future__ import annotations

import importlib
import os
import sys

# Before numpy loads: OpenBLAS's thread pool makes the many small (N,3)@(3,3) products of the build
# and the renderer ~30x slower on a loaded 2-core machine (measured in server/evaluation); the heavy
# parallel parts (pycolmap, llvmpipe) have their own threads. Override by setting the variable.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# subcommand → (module, one-line help). Each module exposes `main(argv: list[str]) -> int`.
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("worker.synthetic.cli", "render a synthetic street scene with ground truth"),
    "build": ("worker.build_cli", "photos → packaged warp dataset"),
    "inspect": ("proto.inspect_cli", "summarise (and verify) a packaged warp dataset"),
    "render": ("server.render.cli", "render a pose or a camera path offline (PNG or MP4)"),
    "eval": ("server.evaluation.cli", "leave-one-out evaluation of render modes"),
    "serve": ("server.serve_cli", "REST API + embedded queue consumer + render sessions"),
    "worker": ("worker.worker_cli", "standalone queue consumer (Redis mode)"),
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
