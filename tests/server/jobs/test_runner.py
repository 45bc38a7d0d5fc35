"""Job records: leases, the reaper (dead workers), attempts, part claims, failures keep their log."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import pytest

from server.core.config import Settings
from server.ids import now_ms
from server.jobs.records import new_job_record
from server.jobs.tasks import Tasks, make_tasks
from server.storage import Storage
from server.uploads import PhotosetWriter


@pytest.fixture
def tasks(tmp_path: Path) -> Tasks:
    return make_tasks(Settings(storage=tmp_path / "st", job_lease_s=5, job_max_attempts=2, part_claim_s=1))


def _running(tasks: Tasks, expires_in_s: float, attempts: int = 1) -> str:
    rec = new_job_record("build", options={}, photoset_id="0" * 16)
    rec.update(
        state="running",
        attempts=attempts,
        lease={"owner": "host:1:1", "expires_ms": now_ms() + expires_in_s * 1000},
        started_ms=now_ms(),
    )
    tasks.runner.storage.create_job(rec)
    return str(rec["id"])


def test_stale_lease_is_requeued_from_its_cache(tasks: Tasks) -> None:
    jid = _running(tasks, expires_in_s=-1)
    assert tasks.runner.reap_stale_jobs() == [jid]
    rec = tasks.runner.storage.get_job(jid)
    assert rec["state"] == "queued" and rec["lease"] is None
    assert any("stopped renewing its lease" in line for line in rec["log"])
    assert tasks.huey.pending_count() == 1


def test_live_lease_is_left_alone(tasks: Tasks) -> None:
    jid = _running(tasks, expires_in_s=30)
    assert tasks.runner.reap_stale_jobs() == []
    assert tasks.runner.storage.get_job(jid)["state"] == "running"


def test_dead_worker_with_no_attempts_left_fails_with_its_log(tasks: Tasks) -> None:
    jid = _running(tasks, expires_in_s=-1, attempts=2)
    tasks.runner.reap_stale_jobs()
    rec = tasks.runner.storage.get_job(jid)
    assert rec["state"] == "failed" and "no attempts left" in rec["error"] and rec["finished_ms"]
    assert tasks.huey.pending_count() == 0


def test_job_past_its_timeout_fails(tmp_path: Path) -> None:
    t = make_tasks(Settings(storage=tmp_path / "st", job_timeout_s=5))
    jid = _running(t, expires_in_s=60)
    t.runner.storage.update_job(jid, lambda r: r.update(started_ms=now_ms() - 6000))
    t.runner.reap_stale_jobs()
    assert "timed out" in t.runner.storage.get_job(jid)["error"]


def test_a_leased_job_is_not_run_twice(tasks: Tasks) -> None:
    jid = _running(tasks, expires_in_s=30)
    tasks.runner.run_job(jid)  # another worker holds it: skipped
    rec = tasks.runner.storage.get_job(jid)
    assert rec["state"] == "running" and rec["attempts"] == 1 and rec["lease"]["owner"] == "host:1:1"


def test_unusable_photos_fail_the_job_with_the_reason_and_keep_the_photos(tasks: Tasks) -> None:
    storage: Storage = tasks.runner.storage
    w = PhotosetWriter(storage, 1 << 30, 100, 100)
    small = cv2.imencode(".jpg", np.zeros((50, 60, 3), np.uint8))[1].tobytes()
    w.add_file("a.jpg", io.BytesIO(small))
    ps = w.publish("too small")
    rec = new_job_record("build", options={}, photoset_id=ps["id"])
    storage.create_job(rec)
    tasks.runner.run_job(rec["id"])
    done = storage.get_job(rec["id"])
    assert done["state"] == "failed" and done["lease"] is None
    assert "usable" in done["error"] or "photo" in done["error"]
    assert any("failed" in line for line in done["log"])
    assert (storage.photoset_dir(ps["id"]) / "photos" / "a.jpg").is_file()
    assert storage.list_datasets() == []


def test_part_claims_are_exclusive_until_stale(tasks: Tasks) -> None:
    r = tasks.runner
    jid = _running(tasks, 30)
    assert r._try_claim(jid, "superpixels", 0, "a")
    assert r._try_claim(jid, "superpixels", 0, "a")  # own claim
    assert not r._try_claim(jid, "superpixels", 0, "b")
    path = r._claim_path(jid, "superpixels", 0)
    path.write_text('{"owner": "a", "expires_ms": 0}')  # a dead claimant
    assert r._try_claim(jid, "superpixels", 0, "b")
