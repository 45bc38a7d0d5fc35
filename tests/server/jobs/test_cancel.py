"""Cancelling jobs and running them in child processes (server.jobs.isolation): a queued job ends at
once, a running one stops at its next progress report (thread) or is stopped (process: a real render
in a real child), a dead worker's cancelled job is closed by the reaper, and a job process that dies is
a transient failure."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor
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
from tests.server.conftest import publish_synthetic_dataset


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


def _real_render_job(storage: Storage, frames: int = 3000) -> str:
    """A render job of a real (small, synthetic) dataset that runs for a while in its child process."""
    did = publish_synthetic_dataset(storage)
    path = {
        "format": "ibr-camera-path",
        "version": 1,
        "fps": 30,
        "size": [160, 120],
        "frames": [{"position": [0.001 * i, 0, 0], "quaternion": [1, 0, 0, 0]} for i in range(frames)],
    }
    rec = new_job_record("render", options={"path": path}, dataset_id=did)
    storage.create_job(rec)
    return rec["id"]


def _when(condition: Any, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.05)


def test_a_job_process_is_stopped_on_cancel_and_its_files_removed(tmp_path: Path) -> None:
    tasks = _tasks(tmp_path, "process")
    storage = tasks.runner.storage
    jid = _real_render_job(storage)
    with ThreadPoolExecutor(1) as pool:
        run = pool.submit(tasks.runner.run_job, jid)  # the worker thread
        _when(lambda: storage.get_job(jid)["progress"] > 0)  # the child is rendering frames
        storage.update_job(jid, request_cancel)  # the user's DELETE
        run.result(timeout=60)
    rec = storage.get_job(jid)
    assert rec["state"] == "cancelled" and rec["progress"] < 0.9
    assert not storage.partial_render_path(jid).exists() and not storage.render_path(jid).exists()
    assert multiprocessing.active_children() == []  # the child was reaped


def test_a_job_process_that_dies_is_a_transient_failure(tmp_path: Path) -> None:
    tasks = _tasks(tmp_path, "process")
    storage = tasks.runner.storage
    jid = _real_render_job(storage)
    with ThreadPoolExecutor(1) as pool:
        run = pool.submit(tasks.runner.run_job, jid)
        _when(lambda: storage.get_job(jid)["progress"] > 0)
        (child,) = [p for p in multiprocessing.active_children() if p.name == "ibr-job"]
        assert child.pid is not None
        os.kill(child.pid, signal.SIGKILL)  # as the kernel's OOM killer would
        with pytest.raises(RetryJob):
            run.result(timeout=60)
    rec = storage.get_job(jid)
    assert rec["state"] == "queued" and "exited with code -9" in str(rec["error"])
    assert not storage.partial_render_path(jid).exists()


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
