"""How a job ends when its step fails: which errors are final and which are retried, what the record
and its log say, giving up after the last attempt, and render jobs' progress and result. The render step
is injected (`runner.render_camera_path`), as in test_runner.py."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from huey import MemoryHuey

from proto.package import PackageError
from server.core.config import Settings
from server.ids import now_ms
from server.jobs import runner as runner_module
from server.jobs.records import JobRecord, new_job_record
from server.jobs.runner import RetryJob
from server.jobs.tasks import Tasks, make_tasks
from server.storage import NotFoundError
from worker.build import BuildError


@pytest.fixture
def tasks(tmp_path: Path) -> Tasks:
    settings = Settings(
        storage=tmp_path / "st", job_max_attempts=3, render_backend="reference", job_isolation="thread"
    )
    return make_tasks(settings, MemoryHuey("failures", results=False))


def _render_job(tasks: Tasks, **fields: Any) -> str:
    rec = new_job_record("render", options={"path": [], "fps": 5}, dataset_id="0123456789abcdef")
    rec.update(fields)  # type: ignore[typeddict-item]
    tasks.runner.storage.create_job(rec)
    return str(rec["id"])


def _failing(monkeypatch: pytest.MonkeyPatch, error: Exception) -> None:
    def render(*_a: object, **_kw: object) -> dict[str, Any]:
        raise error

    monkeypatch.setattr(runner_module, "render_camera_path", render)


@pytest.mark.parametrize(
    ("error", "message"),
    [
        (BuildError("only 1 usable photo(s) of 3"), "only 1 usable photo(s) of 3"),
        (PackageError("manifest.json: missing"), "PackageError: manifest.json: missing"),
        (ValueError("path needs 2 keyframes"), "ValueError: path needs 2 keyframes"),
        (FileNotFoundError("no such file: x.npy"), "FileNotFoundError: no such file: x.npy"),
        (NotFoundError("dataset 0123456789abcdef"), "NotFoundError: dataset 0123456789abcdef"),
    ],
)
def test_a_permanent_error_fails_the_job_at_once(
    tasks: Tasks, monkeypatch: pytest.MonkeyPatch, error: Exception, message: str
) -> None:
    _failing(monkeypatch, error)
    jid = _render_job(tasks)
    tasks.runner.run_job(jid)  # not raised: huey must not retry it
    rec = tasks.runner.storage.get_job(jid)
    assert (rec["state"], rec["error"], rec["attempts"], rec["lease"]) == ("failed", message, 1, None)
    assert rec["log"][-1].endswith(f"failed: {message}") and len(rec["log"]) == 1  # no traceback line


def test_a_transient_error_is_logged_with_its_type_and_requeued(
    tasks: Tasks, monkeypatch: pytest.MonkeyPatch
) -> None:
    _failing(monkeypatch, ConnectionResetError("EGL context lost"))
    jid = _render_job(tasks)
    with pytest.raises(RetryJob):  # huey retries the task
        tasks.runner.run_job(jid)
    rec = tasks.runner.storage.get_job(jid)
    assert (rec["state"], rec["error"], rec["lease"]) == (
        "queued",
        "ConnectionResetError: EGL context lost",
        None,
    )
    assert [line.split(" ", 1)[1] for line in rec["log"]] == [
        "ConnectionResetError: EGL context lost",
        "transient failure, will retry: ConnectionResetError: EGL context lost",
    ]


def test_the_last_attempt_fails_on_a_transient_error(tasks: Tasks, monkeypatch: pytest.MonkeyPatch) -> None:
    _failing(monkeypatch, TimeoutError("render host timed out"))
    jid = _render_job(tasks, attempts=2)  # two attempts went before: this is the third of 3
    tasks.runner.run_job(jid)  # not raised: no retry left
    rec = tasks.runner.storage.get_job(jid)
    assert (rec["state"], rec["error"], rec["attempts"]) == (
        "failed",
        "TimeoutError: render host timed out",
        3,
    )
    assert any("attempt 3 by" in line and "(resuming from cached stages)" in line for line in rec["log"])


def test_a_job_out_of_attempts_gives_up_with_its_last_error(tasks: Tasks) -> None:
    jid = _render_job(tasks, attempts=3, error="OSError: disk full")
    tasks.runner.run_job(jid)
    rec = tasks.runner.storage.get_job(jid)
    assert (rec["state"], rec["error"]) == ("failed", "gave up after 3 attempts (last: OSError: disk full)")
    other = _render_job(tasks, attempts=3)
    tasks.runner.run_job(other)
    assert tasks.runner.storage.get_job(other)["error"] == "gave up after 3 attempts (last: worker lost)"


def test_a_record_without_attempts_counts_from_one(tasks: Tasks, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner_module, "render_camera_path", lambda *_a, **_kw: {"frames": 1})
    jid = _render_job(tasks)

    def forget_attempts(r: JobRecord) -> None:
        del r["attempts"]  # type: ignore[misc]  # as written before attempts were counted

    tasks.runner.storage.update_job(jid, forget_attempts)
    tasks.runner.run_job(jid)
    rec = tasks.runner.storage.get_job(jid)
    assert rec["state"] == "succeeded" and rec["attempts"] == 1 and rec["log"] == []  # no "attempt" line


def test_an_error_after_the_lease_was_taken_over_leaves_the_record_alone(
    tasks: Tasks, monkeypatch: pytest.MonkeyPatch
) -> None:
    storage = tasks.runner.storage
    jid = _render_job(tasks)
    after: dict[str, JobRecord] = {}

    def render(*_a: object, **_kw: object) -> dict[str, Any]:
        def take_over(r: JobRecord) -> None:
            r["lease"] = {"owner": "other:2:2", "expires_ms": now_ms() + 60_000}

        after["rec"] = storage.update_job(jid, take_over)
        raise ConnectionResetError("lost it")

    monkeypatch.setattr(runner_module, "render_camera_path", render)
    tasks.runner.run_job(jid)  # running elsewhere now: nothing to retry here
    assert storage.get_job(jid) == after["rec"]


def test_a_render_without_a_dataset_fails(tasks: Tasks) -> None:
    rec = new_job_record("render", options={"path": []})
    tasks.runner.storage.create_job(rec)
    tasks.runner.run_job(rec["id"])
    done = tasks.runner.storage.get_job(rec["id"])
    assert (done["state"], done["error"]) == (
        "failed",
        f"ValueError: render job {rec['id']} names no dataset",
    )


def test_a_render_job_reports_progress_and_its_result(tasks: Tasks, monkeypatch: pytest.MonkeyPatch) -> None:
    storage = tasks.runner.storage
    jid = _render_job(tasks)
    calls: list[dict[str, Any]] = []
    seen: list[tuple[str | None, float]] = []

    def render(dataset_dir: Path, options: dict[str, Any], out: Path, backend: str, progress: Any) -> dict:
        calls.append({"dataset_dir": dataset_dir, "options": options, "out": out, "backend": backend})
        for frac in (0.123456, 0.5, 1.0):
            progress(frac)
            rec = storage.get_job(jid)
            seen.append((rec["stage"], rec["progress"]))
        return {"frames": 12, "fps": 5}

    monkeypatch.setattr(runner_module, "render_camera_path", render)
    tasks.runner.run_job(jid)
    rec = storage.get_job(jid)
    assert (
        rec["state"] == "succeeded" and rec["result"] == {"frames": 12, "fps": 5} and rec["progress"] == 1.0
    )
    assert seen == [("render", 0.1235), ("render", 0.5), ("render", 0.99)]  # 1 only once it succeeded
    (call,) = calls
    assert call["dataset_dir"] == storage.dataset_dir("0123456789abcdef")
    assert call["options"] == {"path": [], "fps": 5} and call["backend"] == "reference"
    assert call["out"] == storage.render_path(jid)


def test_a_missing_job_is_skipped(tasks: Tasks) -> None:
    tasks.runner.run_job("0123456789abcdef")  # deleted meanwhile: nothing to do, nothing raised
    with pytest.raises(NotFoundError):
        tasks.runner.storage.get_job("0123456789abcdef")


def test_a_finished_job_is_not_run_again(tasks: Tasks, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    monkeypatch.setattr(runner_module, "render_camera_path", lambda *_a, **_kw: calls.append(1) or {})
    jid = _render_job(tasks, state="succeeded")
    tasks.runner.run_job(jid)
    assert calls == [] and tasks.runner.storage.get_job(jid)["attempts"] == 0


def test_a_job_whose_record_is_gone_or_malformed_is_not_cancelled(tasks: Tasks) -> None:
    assert tasks.runner._cancel_requested("0123456789abcdef") is False  # deleted meanwhile
    assert tasks.runner._cancel_requested("not-an-id") is False


def test_finishing_a_cancel_needs_a_running_job_held_by_its_owner(tasks: Tasks) -> None:
    storage = tasks.runner.storage
    held = _render_job(tasks, state="running", lease={"owner": "other:2:2", "expires_ms": now_ms() + 60_000})
    tasks.runner._finish_cancel(held, "me:1:1")  # someone else holds it: not ours to close
    assert storage.get_job(held)["state"] == "running"
    tasks.runner._finish_cancel(held, None)  # whoever holds it (the reaper's view)
    assert storage.get_job(held)["state"] == "cancelled"
    finished = _render_job(tasks, state="succeeded")
    tasks.runner._finish_cancel(finished, None)
    assert storage.get_job(finished)["state"] == "succeeded"
