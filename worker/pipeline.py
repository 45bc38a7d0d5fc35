"""Stage runner: named stages of (inputs, dataclass config) → outputs, cached on disk so a rerun resumes.

A stage's cache key is a hash of its name, its code version, its config and the keys of the stages it
reads, so changing one config field reruns that stage and everything downstream, nothing upstream.
The first stage's key also covers the bytes of the input photos (see `Pipeline(source_key=...)`).

Per-image stages (`Stage.per_image`) run image by image, each result cached on its own; that is the
unit a queue fans out to several workers (`Pipeline.run_image`), and `Pipeline.run` merges them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import pickle
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

ProgressFn = Callable[[str, float], None]
"""progress(stage_name, fraction_done_in_0_1)."""


@dataclass(frozen=True)
class Stage:
    """One named step. `run(config, **deps)` → artifact, or per image `per_image(config, i, **deps)` →
    part i and `merge(config, parts, **deps)` → artifact; `count(**deps)` gives the number of images."""

    name: str
    config: Any
    deps: tuple[str, ...] = ()
    run: Callable[..., Any] | None = None
    per_image: Callable[..., Any] | None = None
    merge: Callable[..., Any] | None = None
    count: Callable[..., int] | None = None
    version: str = "1"
    """Bump when the stage's code changes its output, to invalidate old caches."""


def config_fingerprint(config: Any) -> str:
    """Stable JSON of a (possibly nested) dataclass config."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        payload: Any = dataclasses.asdict(config)
    else:
        payload = config
    return json.dumps(payload, sort_keys=True, default=str)


def hash_files(paths: Sequence[Path]) -> str:
    """SHA-256 over the names and bytes of files, in order."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode())
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _atomic_pickle(obj: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".pkl")
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _load_pickle(path: Path) -> Any | None:
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ValueError):
        return None  # missing or corrupt cache entry: recompute


@dataclass
class Pipeline:
    """An ordered list of stages over one cache directory."""

    stages: list[Stage]
    cache_dir: Path
    source_key: str = ""
    """Hash of everything outside the stages that determines the result (input photo bytes)."""
    inputs: dict[str, Any] = field(default_factory=dict)
    """Named constants stages may depend on (e.g. "photos": list of paths); covered by source_key."""
    progress: ProgressFn = field(default=lambda _stage, _fraction: None)
    timings: dict[str, float] = field(default_factory=dict)
    cached: dict[str, bool] = field(default_factory=dict)
    _keys: dict[str, str] = field(default_factory=dict)
    _results: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.cache_dir = Path(self.cache_dir)
        names = [s.name for s in self.stages]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate stage names in {names}")
        self._by_name = {s.name: s for s in self.stages}

    def key(self, name: str) -> str:
        """Cache key of a stage (hash of its config, version, and upstream keys)."""
        if name in self.inputs:
            return hashlib.sha256(f"input:{name}:{self.source_key}".encode()).hexdigest()[:24]
        if name not in self._keys:
            st = self._by_name[name]
            h = hashlib.sha256()
            h.update(f"{st.name}:{st.version}:{config_fingerprint(st.config)}".encode())
            h.update(self.source_key.encode())
            for d in st.deps:
                h.update(self.key(d).encode())
            self._keys[name] = h.hexdigest()[:24]
        return self._keys[name]

    def _path(self, name: str, part: int | None = None) -> Path:
        suffix = "" if part is None else f"-img{part:04d}"
        return self.cache_dir / name / f"{self.key(name)}{suffix}.pkl"

    def result(self, name: str) -> Any:
        """The output of stage `name`, computing it (and its dependencies) if not cached."""
        if name in self._results:
            return self._results[name]
        if name in self.inputs:
            return self.inputs[name]
        st = self._by_name[name]
        deps = {d: self.result(d) for d in st.deps}
        path = self._path(name)
        out = _load_pickle(path)
        t0 = time.perf_counter()
        if out is not None:
            self.cached[name] = True
            log.info("stage %s: cached (%s)", name, path.name)
            self.timings.setdefault(name, 0.0)
        else:
            self.cached[name] = False
            self.progress(name, 0.0)
            if st.per_image is not None:
                assert st.merge is not None and st.count is not None, f"{name}: per-image needs merge+count"
                n = st.count(**deps)
                parts = []
                for i in range(n):
                    parts.append(self._image_part(st, i, deps))
                    self.progress(name, (i + 1) / max(n, 1))
                out = st.merge(st.config, parts, **deps)
            else:
                assert st.run is not None, f"stage {name} has neither run nor per_image"
                out = st.run(st.config, **deps)
            _atomic_pickle(out, path)
            self.timings[name] = time.perf_counter() - t0
            log.info("stage %s: %.2f s", name, self.timings[name])
        self.progress(name, 1.0)
        self._results[name] = out
        return out

    def _image_part(self, st: Stage, i: int, deps: dict[str, Any]) -> Any:
        path = self._path(st.name, i)
        part = _load_pickle(path)
        if part is None:
            assert st.per_image is not None
            part = st.per_image(st.config, i, **deps)
            _atomic_pickle(part, path)
        return part

    def run_image(self, name: str, i: int) -> None:
        """Compute and cache part i of a per-image stage (what a fanned-out queue task does)."""
        st = self._by_name[name]
        deps = {d: self.result(d) for d in st.deps}
        self._image_part(st, i, deps)

    def image_count(self, name: str) -> int:
        """Number of parts of a per-image stage (its dependencies are computed if needed)."""
        st = self._by_name[name]
        assert st.count is not None
        return st.count(**{d: self.result(d) for d in st.deps})

    def run(self, until: str | None = None) -> dict[str, Any]:
        """Run all stages in order (or up to and including `until`); returns {name: output}."""
        for st in self.stages:
            self.result(st.name)
            if st.name == until:
                break
        return dict(self._results)
