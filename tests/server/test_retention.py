"""`ibr gc` (server.retention): interrupted uploads, old build caches and orphans go; photos, datasets,
job records and logs stay; a dry run removes nothing; the per-owner byte count."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from server.ids import now_ms
from server.jobs.records import mark_failed, new_job_record
from server.retention import owner_bytes, tree_bytes
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import REPO_ROOT

DAY_S = 24 * 3600.0


def _gc(root: Path, *args: str) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-m", "cli.main", "gc", "--storage", str(root), "--json", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return dict(json.loads(out.stdout))


def _old(path: Path, age_s: float) -> None:
    t = time.time() - age_s
    os.utime(path, (t, t))


def _job_with_cache(storage: Storage, finished_ago_s: float | None) -> str:
    rec = new_job_record("build", options={}, photoset_id="0" * 16, owner="alice")
    if finished_ago_s is not None:
        mark_failed(rec, "boom")
        rec["finished_ms"] = now_ms() - finished_ago_s * 1000
    storage.create_job(rec)
    build = storage.job_dir(rec["id"]) / "build"
    (build / "cache").mkdir(parents=True)
    (build / "cache" / "stage.npz").write_bytes(b"x" * 50_000)
    (build / "build.log").write_text("the failure's story\n")
    return rec["id"]


def test_gc_removes_leftovers_and_old_caches_and_keeps_what_users_own(tmp_path: Path) -> None:
    storage = Storage(tmp_path / "st")
    stale = storage.root / "photosets" / ".tmp-0123456789abcdef"
    (stale / "photos").mkdir(parents=True)
    (stale / "photos" / "a.jpg").write_bytes(b"y" * 10_000)
    _old(stale, 2 * 3600)
    fresh = storage.root / "photosets" / ".tmp-fedcba9876543210"  # an upload in progress
    fresh.mkdir()
    old_failed = _job_with_cache(storage, finished_ago_s=2 * DAY_S)
    recent_failed = _job_with_cache(storage, finished_ago_s=60)
    running = _job_with_cache(storage, finished_ago_s=None)
    orphan = storage.root / "jobs" / "00000000000000aa"
    orphan.mkdir()
    (orphan / "x.bin").write_bytes(b"z" * 1000)
    (storage.root / "renders" / "00000000000000bb.mp4").write_bytes(b"v" * 2000)
    did = publish_synthetic_dataset(storage, owner="alice")
    share = {"id": "00000000000000cc", "dataset_id": "00000000000000dd", "owner": "alice", "sha256": "0"}
    storage.write_share(share)

    expected = ["photosets/.tmp-0123456789abcdef", f"jobs/{old_failed}/build/cache", "jobs/00000000000000aa"]
    expected += ["renders/00000000000000bb.mp4", "shares/00000000000000cc.json"]
    expected.append(f"jobs/{did}")  # the helper built it in a job folder it made no record for
    freed = sum(tree_bytes(storage.root / p) for p in expected)
    dry = _gc(storage.root, "--dry-run")
    assert dry["dry_run"] and stale.exists() and orphan.exists()
    report = _gc(storage.root)
    assert sorted(report["removed"]) == sorted(dry["removed"]) == sorted(expected)
    assert report["bytes_freed"] == dry["bytes_freed"] == freed > 63_000
    assert not stale.exists() and fresh.exists() and not orphan.exists()
    # a failed job keeps its record and its log; younger caches and running jobs are left alone
    assert storage.get_job(old_failed)["state"] == "failed"
    assert (storage.job_dir(old_failed) / "build" / "build.log").read_text() == "the failure's story\n"
    for jid in (recent_failed, running):
        assert (storage.job_dir(jid) / "build" / "cache" / "stage.npz").is_file()
    assert storage.dataset_exists(did)  # its own links to the package files survive the build folder
    assert (storage.dataset_dir(did) / "manifest.json").is_file()
    assert _gc(storage.root)["removed"] == []  # nothing left to collect


def test_owner_bytes_counts_an_owners_photosets_and_datasets_only(tmp_path: Path) -> None:
    storage = Storage(tmp_path / "st")
    mine = publish_synthetic_dataset(storage, owner="alice")
    publish_synthetic_dataset(storage, owner="bob")
    size = tree_bytes(storage.dataset_dir(mine))
    assert size > 10_000
    assert owner_bytes(storage, "alice") == size
    assert owner_bytes(storage, "carol") == 0
