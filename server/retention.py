"""Storage lifecycle: what `ibr gc` (and each reaper, every `Settings.gc_interval_s`) removes, and how
much an owner stores (the per-owner quota).

Removed:
- staging and trash folders (``.tmp-*``, ``.del-*``) older than `Settings.staging_max_age_s`: uploads or
  publishes that a crash interrupted;
- the build cache of finished jobs (``jobs/<id>/build/cache``, ``claims/``) older than
  `Settings.cache_retention_s`: a succeeded build's dataset holds its own links to the package files,
  and a failed one keeps its photos (the photoset) and its log (``build.log`` and the record), which is
  what DESIGN.md asks of a failed job;
- orphans: job folders and videos whose job record is gone, share links whose dataset is gone.
Never removed: photosets, datasets, job records and logs — those go only through the API's DELETE.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from server.core.config import Settings
from server.ids import is_id, now_ms
from server.jobs.records import is_terminal
from server.storage import NotFoundError, Storage

log = logging.getLogger(__name__)


@dataclass
class GcReport:
    """What one collection removed (or would remove, in a dry run)."""

    removed: list[str] = field(default_factory=list)
    """Paths relative to the storage root."""
    bytes_freed: int = 0


def tree_bytes(path: Path) -> int:
    """Bytes of the files under `path` (a hard-linked file counts in every tree that holds it)."""
    if path.is_file():
        return path.stat().st_size
    total = 0
    for p in path.rglob("*"):
        with contextlib.suppress(OSError):
            if p.is_file() and not p.is_symlink():
                total += p.stat().st_size
    return total


def owner_bytes(storage: Storage, owner: str) -> int:
    """What `owner` stores: its photosets' and its datasets' files."""
    total = 0
    for kind, reader in (("photosets", storage.get_photoset), ("datasets", storage.get_dataset)):
        for d in (storage.root / kind).iterdir():
            if not is_id(d.name):
                continue
            with contextlib.suppress(NotFoundError, ValueError):
                if reader(d.name).get("owner") == owner:
                    total += tree_bytes(d)
    return total


def collect_garbage(storage: Storage, settings: Settings, dry_run: bool = False) -> GcReport:
    """Remove what the module docstring lists; returns what was (or would be) removed."""
    report = GcReport()
    now_s = time.time()

    def remove(path: Path) -> None:
        report.removed.append(str(path.relative_to(storage.root)))
        report.bytes_freed += tree_bytes(path)
        if not dry_run:
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)

    for kind in ("photosets", "datasets", "jobs"):
        for d in (storage.root / kind).iterdir():
            stale = now_s - d.stat().st_mtime > settings.staging_max_age_s
            if d.name.startswith((".tmp-", ".del-")) and stale:
                remove(d)
    _collect_jobs(storage, settings, remove)
    for share in (storage.root / "shares").glob("*.json"):
        with contextlib.suppress(NotFoundError, ValueError):
            if is_id(share.stem) and not storage.dataset_exists(storage.get_share(share.stem)["dataset_id"]):
                remove(share)
    if report.removed:
        log.info("gc: %d paths, %d bytes%s", len(report.removed), report.bytes_freed, " (dry run)" * dry_run)
    return report


def _collect_jobs(storage: Storage, settings: Settings, remove: Callable[[Path], None]) -> None:
    records = {r["id"]: r for r in storage.list_jobs()}
    cutoff_ms = now_ms() - settings.cache_retention_s * 1000
    for d in (storage.root / "jobs").iterdir():
        if not (d.is_dir() and is_id(d.name)):
            continue
        rec = records.get(d.name)
        if rec is None:
            remove(d)  # an orphan: its record was deleted
        elif is_terminal(rec) and float(rec.get("finished_ms") or 0) < cutoff_ms:
            for sub in (d / "build" / "cache", d / "claims"):
                if sub.exists():
                    remove(sub)
    for video in (storage.root / "renders").iterdir():
        jid = video.name.lstrip(".").split(".", 1)[0]
        if is_id(jid) and jid not in records:
            remove(video)
