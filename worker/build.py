"""`ibr build`: photos → packaged warp dataset, as an ordered list of cached stages.

Every stage lives in `worker/stages/<name>.py` and exposes `Config` (a dataclass whose fields carry
docstrings) and `stage(config) -> pipeline.Stage`. Stage modules are imported only when a build
reaches them, so `--until superpixels` needs only the reconstruction stages.

Layout under OUT_DIR: `manifest.json` (the commit point, written last), the package files next to it,
`cache/` (stage outputs, keyed by hash: a rerun resumes), `build.log`.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from worker.pipeline import Pipeline, ProgressFn, Stage, hash_files
from worker.publish import publish_build

log = logging.getLogger(__name__)

STAGE_ORDER: tuple[str, ...] = (
    "ingest",
    "calibrate",
    "densify",
    "depth_samples",
    "superpixels",
    "sky",
    "depth_synthesis",
    "correspondences",
    "warp_operators",
    "proxy_mesh",
)
"""Publishing (manifest + package files, atomically) follows the stages: see worker.publish."""


class BuildError(Exception):
    """A build that cannot go on (too few usable or registered photos…); the message says why."""


@dataclass
class BuildConfig:
    """Per-stage configs, keyed by stage name; defaults are each stage module's `Config()`."""

    stages: dict[str, Any] = field(default_factory=dict)

    def for_stage(self, name: str) -> Any:
        if name not in self.stages:
            self.stages[name] = stage_module(name).Config()
        return self.stages[name]

    def set(self, assignment: str) -> None:
        """Apply "stage.field=value" (value parsed as the field's type)."""
        lhs, _, value = assignment.partition("=")
        name, _, fname = lhs.partition(".")
        if name not in STAGE_ORDER or not fname or not value:
            raise ValueError(
                f"--set expects STAGE.FIELD=VALUE with STAGE in {list(STAGE_ORDER)}, got {assignment!r}"
            )
        cfg = self.for_stage(name)
        fields = {f.name: f for f in dataclasses.fields(cfg)}
        if fname not in fields:
            raise ValueError(f"stage {name} has no option {fname!r}; options: {sorted(fields)}")
        current = getattr(cfg, fname)
        if isinstance(current, bool):
            parsed: Any = value.lower() in ("1", "true", "yes", "on")
        elif isinstance(current, (int, float)):
            parsed = type(current)(value)
        else:
            parsed = value
        self.stages[name] = dataclasses.replace(cfg, **{fname: parsed})


def stage_module(name: str) -> Any:
    return importlib.import_module(f"worker.stages.{name}")


def list_photos(photos_dir: Path) -> list[Path]:
    """Every regular file in the folder (ingest decides what is a usable photo), sorted by name."""
    if not photos_dir.is_dir():
        raise BuildError(f"{photos_dir}: not a folder of photos")
    return sorted(p for p in photos_dir.iterdir() if p.is_file() and not p.name.startswith("."))


def make_pipeline(photos_dir: Path, out_dir: Path, cameras_file: Path | None = None,
                  config: BuildConfig | None = None, until: str | None = None,
                  progress: ProgressFn | None = None) -> Pipeline:
    """The build's pipeline (not yet run). `until` limits which stage modules are imported."""
    config = config or BuildConfig()
    photos = list_photos(photos_dir)
    extra = [cameras_file] if cameras_file else []
    names = STAGE_ORDER[: STAGE_ORDER.index(until) + 1] if until else STAGE_ORDER
    stages: list[Stage] = [stage_module(n).stage(config.for_stage(n)) for n in names]
    return Pipeline(
        stages=stages,
        cache_dir=out_dir / "cache",
        source_key=hash_files(photos + extra),
        inputs={"photos": photos, "known_cameras": cameras_file, "out_dir": out_dir},
        progress=progress or (lambda _stage, _fraction: None),
    )


def run_build(photos_dir: Path, out_dir: Path, cameras_file: Path | None = None,
              config: BuildConfig | None = None, until: str | None = None,
              progress: ProgressFn | None = None,
              on_pipeline: Callable[[Pipeline], None] | None = None) -> dict[str, Any]:
    """Run the build; returns the manifest (also written to OUT_DIR/manifest.json).

    Raises BuildError with a user-facing message on unusable input; the log stays in OUT_DIR/build.log.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(out_dir / "build.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level > logging.INFO or root.level == logging.NOTSET:
        root.setLevel(logging.INFO)
    try:
        pipe = make_pipeline(Path(photos_dir), out_dir, cameras_file, config, until, progress)
        if on_pipeline:
            on_pipeline(pipe)
        results = pipe.run(until=until)
        return publish_build(out_dir, pipe, results)
    except BuildError as e:
        log.error("build failed: %s", e)
        raise
    finally:
        root.removeHandler(handler)
        handler.close()
