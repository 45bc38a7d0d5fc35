"""The storage root shared by the API and every worker (a local folder, or one mounted on all machines).

Layout::

    ROOT/photosets/<id>/photoset.json   metadata (written last)     ROOT/photosets/<id>/photos/*
    ROOT/photosets/<id>/cameras.json    optional known cameras
    ROOT/jobs/<id>.json                 job record (atomic writes, updated under jobs/<id>.lock)
    ROOT/jobs/<id>/                     the job's working folder (build cache, build.log, claims/)
    ROOT/datasets/<id>/                 published datasets: manifest.json + package files + dataset.json
    ROOT/renders/<job id>.mp4           rendered camera paths
    ROOT/shares/<share id>.json         read-only share links on datasets (server.owners)

Everything that readers may see appears atomically: an upload is written to ``photosets/.tmp-<id>``
and renamed; a dataset is assembled in ``datasets/.tmp-<id>`` and renamed (``os.rename`` within one
file system). Names starting with "." are never listed.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import secrets
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, cast

from proto.manifest import write_json_atomic
from server.ids import check_id, is_id, new_id, now_ms
from server.jobs.records import JobRecord

log = logging.getLogger(__name__)


class NotFoundError(KeyError):
    """No photoset/job/dataset with that id (the API answers 404 with this message)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "not found"


class Storage:
    """Paths and atomic operations under one storage root."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        for sub in ("photosets", "jobs", "datasets", "renders", "shares"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------------------------ photosets
    def photoset_dir(self, pid: str) -> Path:
        return self.root / "photosets" / check_id(pid)

    def photoset_staging(self) -> tuple[str, Path]:
        """A fresh id and its hidden staging folder (publish with `publish_photoset`)."""
        pid = new_id()
        tmp = self.root / "photosets" / f".tmp-{pid}"
        (tmp / "photos").mkdir(parents=True)
        return pid, tmp

    def publish_photoset(self, pid: str, tmp: Path, meta: dict[str, Any]) -> dict[str, Any]:
        write_json_atomic(meta, str(tmp / "photoset.json"))
        os.rename(tmp, self.photoset_dir(pid))
        return meta

    def get_photoset(self, pid: str) -> dict[str, Any]:
        return _read_json(self.photoset_dir(pid) / "photoset.json", f"photoset {pid}")

    def delete_photoset(self, pid: str) -> None:
        _delete_dir(self.photoset_dir(pid), f"photoset {pid}")

    # ------------------------------------------------------------------------------------ jobs
    def job_path(self, jid: str) -> Path:
        return self.root / "jobs" / f"{check_id(jid)}.json"

    def job_dir(self, jid: str) -> Path:
        return self.root / "jobs" / check_id(jid)

    def create_job(self, record: JobRecord) -> JobRecord:
        write_json_atomic(record, str(self.job_path(record["id"])))
        return record

    def get_job(self, jid: str) -> JobRecord:
        """The job's record as stored (not validated: records of older versions load unchanged)."""
        return cast(JobRecord, _read_json(self.job_path(jid), f"job {jid}"))

    def list_jobs(self) -> list[JobRecord]:
        out = []
        for p in sorted((self.root / "jobs").glob("*.json")):
            if is_id(p.stem):
                with contextlib.suppress(NotFoundError, ValueError):
                    out.append(cast(JobRecord, _read_json(p, p.stem)))
        return out

    @contextlib.contextmanager
    def job_lock(self, jid: str) -> Iterator[None]:
        """Exclusive lock on a job record across processes (flock on jobs/<id>.lock)."""
        path = self.root / "jobs" / f"{check_id(jid)}.lock"
        with open(path, "a+") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    def update_job(self, jid: str, change: Callable[[JobRecord], JobRecord | None]) -> JobRecord:
        """Read-modify-write a job record under its lock. `change` edits the dict in place (or returns
        None to leave it untouched); the new record is written atomically and returned."""
        with self.job_lock(jid):
            rec = self.get_job(jid)
            before = json.dumps(rec, sort_keys=True)
            result = change(rec)
            if result is not None:
                rec = result
            if json.dumps(rec, sort_keys=True) != before:
                rec["updated_ms"] = now_ms()
                write_json_atomic(rec, str(self.job_path(jid)))
            return rec

    def remove_job_outputs(self, jid: str) -> None:
        """Remove what a job wrote (its working folder: build cache, claims, log; its video and any
        partial one). A published dataset stays: it holds its own links to the package files."""
        with contextlib.suppress(NotFoundError):
            _delete_dir(self.job_dir(jid), f"job {jid}")
        for path in (self.render_path(jid), self.partial_render_path(jid)):
            path.unlink(missing_ok=True)

    def delete_job(self, jid: str) -> None:
        """Remove a finished job: its outputs, then its record and lock file."""
        self.get_job(jid)  # NotFoundError when there is none
        self.remove_job_outputs(jid)
        self.job_path(jid).unlink(missing_ok=True)
        (self.root / "jobs" / f"{check_id(jid)}.lock").unlink(missing_ok=True)

    # ------------------------------------------------------------------------------------ datasets
    def dataset_dir(self, did: str) -> Path:
        return self.root / "datasets" / check_id(did)

    def dataset_exists(self, did: str) -> bool:
        try:
            return (self.dataset_dir(did) / "dataset.json").is_file()
        except ValueError:
            return False

    def get_dataset(self, did: str) -> dict[str, Any]:
        return _read_json(self.dataset_dir(did) / "dataset.json", f"dataset {did}")

    def list_datasets(self) -> list[dict[str, Any]]:
        """Published datasets only (staging folders start with "." and are skipped)."""
        out = []
        for d in sorted((self.root / "datasets").iterdir()):
            if d.is_dir() and is_id(d.name):
                with contextlib.suppress(NotFoundError, ValueError):
                    out.append(_read_json(d / "dataset.json", d.name))
        return sorted(out, key=lambda m: m.get("created_ms", 0))

    def publish_dataset(
        self, did: str, build_dir: Path, meta: dict[str, Any], skip: tuple[str, ...] = ("cache", "claims")
    ) -> Path:
        """Assemble the build's output (minus its cache) in datasets/.tmp-<id>, then rename it into place.

        Files are hard-linked when possible (same file system), copied otherwise. A crash at any point
        leaves either no dataset or the whole one; stale .tmp-* folders are removed by the next publish.
        """
        final = self.dataset_dir(did)
        if final.exists():
            return final  # already published (a retried task): publishing is idempotent
        tmp = self.root / "datasets" / f".tmp-{did}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for src in build_dir.rglob("*"):
            rel = src.relative_to(build_dir)
            if rel.parts[0] in skip or src.name.startswith(".tmp-"):
                continue
            dst = tmp / rel
            if src.is_dir():
                dst.mkdir(parents=True, exist_ok=True)
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
        write_json_atomic(meta, str(tmp / "dataset.json"))
        try:
            os.rename(tmp, final)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            if not final.exists():
                raise
        return final

    def delete_dataset(self, did: str) -> None:
        _delete_dir(self.dataset_dir(did), f"dataset {did}")
        for share in self.list_shares(did):
            self.delete_share(share["id"])

    # ------------------------------------------------------------------------------------ shares
    def share_path(self, sid: str) -> Path:
        return self.root / "shares" / f"{check_id(sid)}.json"

    def write_share(self, record: dict[str, Any]) -> None:
        write_json_atomic(record, str(self.share_path(record["id"])))

    def get_share(self, sid: str) -> dict[str, Any]:
        return _read_json(self.share_path(sid), f"share {sid}")

    def list_shares(self, did: str) -> list[dict[str, Any]]:
        """The share links on dataset `did`."""
        out = []
        for p in sorted((self.root / "shares").glob("*.json")):
            if is_id(p.stem):
                with contextlib.suppress(NotFoundError, ValueError):
                    rec = _read_json(p, p.stem)
                    if rec.get("dataset_id") == did:
                        out.append(rec)
        return out

    def delete_share(self, sid: str) -> None:
        try:
            os.unlink(self.share_path(sid))
        except FileNotFoundError as e:
            raise NotFoundError(f"share {sid} not found") from e

    # ------------------------------------------------------------------------------------ renders
    def render_path(self, jid: str) -> Path:
        return self.root / "renders" / f"{check_id(jid)}.mp4"

    def partial_render_path(self, jid: str) -> Path:
        """Where render.video.write_mp4 writes `render_path(jid)` until it is complete."""
        final = self.render_path(jid)
        return final.with_name(f".{final.stem}.partial{final.suffix}")


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError as e:
        raise NotFoundError(f"{what} not found") from e
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{what}: unreadable record {path.name} ({e})") from e
    if not isinstance(doc, dict):
        raise ValueError(f"{what}: record {path.name} is not a JSON object")
    return doc


def _delete_dir(path: Path, what: str) -> None:
    """Remove a published folder atomically for readers: rename to a hidden name, then delete."""
    if not path.is_dir():
        raise NotFoundError(f"{what} not found")
    trash = path.parent / f".del-{path.name}-{secrets.token_hex(4)}"
    os.rename(path, trash)
    shutil.rmtree(trash, ignore_errors=True)
