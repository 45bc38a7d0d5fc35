"""Cancelling jobs and running them in child processes (server.jobs.isolation): a queued job ends at
once, a running one stops at its next progress report (thread) or at once (process), a dead worker's
cancelled job is closed by the reaper, and a job process that dies is a transient failure."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from server.core.config import Settings
from server.ids import now_ms
from server.jobs import runner as runner_module
from server.jobs.records import new_job_record, request_cancel
from server.jobs.runner import RetryJob
from server.jobs.tasks import Tasks, make_tasks
from server.storage import Storage


def _tasks(tmp_path: Path, isolation: str) -> Tasks:
    return make_tasks(Settings(storage=tmp_path / "st", job_isolation=isolation, job_max_attempts=2))


def _render_job(storage: Storage) -> str:
    rec = new_job_record("render", options={"path": []}, dataset_id="0123456789abcdef")
    storage.create_job(rec)
    storage.render_path(rec["id"]).parent.mkdir(parents=True, exist_ok=True)
    return rec["id"]


def test_a_queued_job_is_cancelled_at_once_and_never_runs(tmp_path: Path) -> None:
    tasks = _tasks(tmp_path, "thread")
    jid = _render_job(tasks.runner.storage)
    rec = tasks.runner.storage.update_job(jid, request_cancel)
    assert rec["state"] == "cancelled" and rec["finished_ms"] and "cancel_requested_ms" not in rec
    tasks.runner.run_job(jid)  # the queue task still fires: it finds a finished job
    assert tasks.runner.storage.get_job(jid) == rec


def _slow_render(storage: Storage, jid: str, frames: list[int], stop_after: int) -> Any:
    def render(*_a: object, progress: Any, out: Path | None = None, **_kw: object) -> dict[str, int]:
        partial = storage.partial_render_path(jid)
        partial.write_bytes(b"frames so far")
        for i in range(200):
            if i == stop_after:
                storage.update_job(jid, request_cancel)  # the user's DELETE, mid-render
            frames.append(i)
            progress(i / 200)
        return {"frames": 200}

    return render


def test_a_running_job_in_a_thread_stops_at_its_next_progress_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tasks = _tasks(tmp_path, "thread")
    storage = tasks.runner.storage
    jid = _render_job(storage)
    frames: list[int] = []
    monkeypatch.setattr(runner_module, "render_camera_path", _slow_render(storage, jid, frames, stop_after=3))
    tasks.runner.run_job(jid)
    assert frames == [0, 1, 2, 3]  # the progress report after the cancel request was the last
    rec = storage.get_job(jid)
    assert rec["state"] == "cancelled" and rec["lease"] is None
    assert not storage.partial_render_path(jid).exists()


def test_a_job_process_is_stopped_at_once_on_cancel(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tasks = _tasks(tmp_path, "process")
    storage = tasks.runner.storage
    jid = _render_job(storage)

    def stuck(*_a: object, **_kw: object) -> dict[str, int]:
        storage.partial_render_path(jid).write_bytes(b"frames so far")
        storage.update_job(jid, request_cancel)
        time.sleep(60)  # no progress report: only stopping the process ends this
        return {"frames": 1}

    monkeypatch.setattr(runner_module, "render_camera_path", stuck)
    tasks.runner.run_job(jid)  # had the process not been stopped, the render would succeed after 60 s
    rec = storage.get_job(jid)
    assert rec["state"] == "cancelled" and not storage.partial_render_path(jid).exists()


def test_a_job_process_that_dies_is_a_transient_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tasks = _tasks(tmp_path, "process")
    storage = tasks.runner.storage
    jid = _render_job(storage)
    monkeypatch.setattr(runner_module, "render_camera_path", lambda *_a, **_kw: os._exit(9))
    with pytest.raises(RetryJob):
        tasks.runner.run_job(jid)
    rec = storage.get_job(jid)
    assert rec["state"] == "queued" and "exited with code 9" in str(rec["error"])


def test_the_reaper_closes_a_cancelled_job_whose_worker_died(tmp_path: Path) -> None:
    tasks = _tasks(tmp_path, "thread")
    storage = tasks.runner.storage
    jid = _render_job(storage)
    storage.update_job(
        jid,
        lambda r: r.update(state="running", attempts=1, lease={"owner": "gone:1:1", "expires_ms": now_ms()}),
    )
    storage.update_job(jid, request_cancel)
    storage.partial_render_path(jid).write_bytes(b"frames so far")
    time.sleep(0.01)
    assert tasks.runner.reap_stale_jobs() == [jid]
    assert storage.get_job(jid)["state"] == "cancelled" and not storage.partial_render_path(jid).exists()
    assert tasks.huey.pending_count() == 0  # not re-enqueued
