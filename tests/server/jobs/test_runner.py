"""Job records: leases, the reaper (dead workers), attempts, part claims, failures keep their log."""

from __future__ import annotations

import io
import logging
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from server.core.config import Settings
from server.ids import now_ms
from server.jobs import runner as runner_module
from server.jobs.records import JobRecord, new_job_record
from server.jobs.runner import JobRunner, RetryJob, log_tail
from server.jobs.tasks import Tasks, make_tasks
from server.storage import Storage
from server.uploads import PhotosetWriter


@pytest.fixture
def tasks(tmp_path: Path) -> Tasks:
    # the lease logic, in the worker thread: monkeypatched renders and their observations stay in this
    # process (job processes are tested in tests/server/jobs/test_isolation.py)
    return make_tasks(
        Settings(
            storage=tmp_path / "st", job_lease_s=5, job_max_attempts=2, part_claim_s=1, job_isolation="thread"
        )
    )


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


def _queued_render(storage: Storage) -> str:
    """A queued render job; each test injects its render step (`runner.render_camera_path`)."""
    rec = new_job_record("render", options={}, dataset_id="0" * 16)
    storage.create_job(rec)
    return str(rec["id"])


def test_a_job_longer_than_its_lease_keeps_it_fresh(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # lease 1.5 s, renewed every 0.5 s (1 s of slack for a late beat on a loaded machine); the render
    # takes over three leases while another worker reaps
    settings = Settings(storage=tmp_path / "st", job_lease_s=1.5, job_max_attempts=2, job_isolation="thread")
    t = make_tasks(settings)
    jid = _queued_render(t.runner.storage)
    other = JobRunner(
        settings, Storage(settings.storage), enqueue_job=lambda _jid: None, enqueue_part=lambda *_a: None
    )
    reaped: list[str] = []
    seen: list[tuple[str, float | None]] = []  # (state, lease expiry) as the other worker sees them

    def slow_render(*_args: object, **_kw: object) -> dict[str, int]:
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            time.sleep(0.15)
            reaped.extend(other.reap_stale_jobs())
            rec = other.storage.get_job(jid)
            seen.append((rec["state"], rec["lease"]["expires_ms"] if rec["lease"] else None))
        return {"frames": 1}

    monkeypatch.setattr(runner_module, "render_camera_path", slow_render)
    t.runner.run_job(jid)

    assert reaped == [], "the other worker took over a job whose worker was alive"
    assert {state for state, _ in seen} == {"running"}
    expiries = [float(e or 0) for _, e in seen]
    assert len(set(expiries)) >= 5 and expiries == sorted(expiries)
    assert expiries[-1] - expiries[0] > 3000  # advanced with the clock, not set once
    rec = t.runner.storage.get_job(jid)
    assert rec["state"] == "succeeded" and rec["attempts"] == 1 and rec["result"] == {"frames": 1}
    assert t.huey.pending_count() == 0


def test_a_transient_failure_is_retried_and_the_retry_succeeds(
    tasks: Tasks, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []

    def flaky_render(*_args: object, **_kw: object) -> dict[str, int]:
        calls.append(1)
        if len(calls) == 1:
            raise ConnectionResetError("EGL context lost")  # an OSError, but not a missing file
        return {"frames": 2}

    monkeypatch.setattr(runner_module, "render_camera_path", flaky_render)
    jid = _queued_render(tasks.runner.storage)
    with pytest.raises(RetryJob):  # raised so that huey retries the task
        tasks.runner.run_job(jid)
    rec = tasks.runner.storage.get_job(jid)
    assert rec["state"] == "queued" and rec["lease"] is None and rec["attempts"] == 1
    assert "EGL context lost" in rec["error"]
    assert any("transient failure, will retry" in line for line in rec["log"])

    tasks.runner.run_job(jid)  # huey's retry
    rec = tasks.runner.storage.get_job(jid)
    assert rec["state"] == "succeeded" and rec["attempts"] == 2 and rec["result"] == {"frames": 2}
    assert rec["error"] is None and rec["lease"] is None
    assert any("attempt 2" in line for line in rec["log"])
    assert any("will retry" in line for line in log_tail(tasks.runner.storage, rec))


def test_a_worker_whose_lease_was_taken_over_stops_without_touching_the_record(
    tasks: Tasks, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    storage: Storage = tasks.runner.storage
    jid = _queued_render(storage)
    taken_over: dict[str, object] = {}

    def render_while_taken_over(*_args: object, progress: Callable[[float], None], **_kw: object) -> dict:
        # meanwhile another worker reclaimed the job (as after a stall that let our lease go stale)
        def take_over(r: JobRecord) -> None:
            r["attempts"] = 2
            r["lease"] = {"owner": "other:2:2", "expires_ms": now_ms() + 60_000}

        taken_over.update(storage.update_job(jid, take_over))
        progress(0.5)  # our next record update finds the lease gone
        return {"frames": 9}

    monkeypatch.setattr(runner_module, "render_camera_path", render_while_taken_over)
    with caplog.at_level(logging.WARNING, logger="server.jobs.runner"):
        tasks.runner.run_job(jid)  # returns: neither a failure nor a retry of ours
    assert [r.levelname for r in caplog.records] == ["WARNING"] and "taken over" in caplog.text

    rec = storage.get_job(jid)
    assert rec == taken_over  # state, lease, progress, log, error: all as the new owner left them
    assert rec["state"] == "running" and rec["lease"]["owner"] == "other:2:2" and rec["result"] is None
    assert tasks.huey.pending_count() == 0
