"""What a job's child process runs (server.jobs.tasks.run_job_in_child), called here in the test process:
it rebuilds the settings from their JSON, runs the job under the lease its parent worker holds, and
exits with FAILED_EXIT when the job failed (the parent reads that exit code)."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.core.config import Settings
from server.ids import now_ms
from server.jobs import runner as runner_module
from server.jobs.records import new_job_record
from server.jobs.runner import FAILED_EXIT
from server.jobs.tasks import make_tasks, run_job_in_child


def _leased_render(settings: Settings, owner: str) -> str:
    storage = make_tasks(settings).runner.storage
    rec = new_job_record("render", options={"path": []}, dataset_id="0123456789abcdef")
    rec.update(state="running", attempts=1, lease={"owner": owner, "expires_ms": now_ms() + 60_000})
    storage.create_job(rec)
    return str(rec["id"])


def test_the_child_runs_the_job_under_its_parents_lease(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[str] = []

    def render(dataset_dir: Path, *_a: object, backend: str, **_kw: object) -> dict[str, int]:
        seen.append(backend)
        return {"frames": 2}

    monkeypatch.setattr(runner_module, "render_camera_path", render)
    settings = Settings(storage=tmp_path / "st", render_backend="reference", job_max_attempts=2)
    jid = _leased_render(settings, "parent:1:1")
    run_job_in_child(settings.model_dump_json(), jid, "parent:1:1")  # returns: the child exits 0
    rec = make_tasks(settings).runner.storage.get_job(jid)
    assert (rec["state"], rec["result"], rec["attempts"]) == ("succeeded", {"frames": 2}, 1)
    assert seen == ["reference"]  # the settings came through their JSON


def test_a_failed_job_makes_the_child_exit_with_failed_exit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def render(*_a: object, **_kw: object) -> dict[str, int]:
        raise ConnectionResetError("EGL context lost")

    monkeypatch.setattr(runner_module, "render_camera_path", render)
    settings = Settings(storage=tmp_path / "st", job_max_attempts=2)
    jid = _leased_render(settings, "parent:1:1")
    with pytest.raises(SystemExit) as e:
        run_job_in_child(settings.model_dump_json(), jid, "parent:1:1")
    assert e.value.code == FAILED_EXIT == 75
    rec = make_tasks(settings).runner.storage.get_job(jid)
    assert (rec["state"], rec["error"]) == ("queued", "ConnectionResetError: EGL context lost")


def test_a_child_whose_lease_was_taken_over_leaves_the_job_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(runner_module, "render_camera_path", lambda *_a, **_kw: {"frames": 1})
    settings = Settings(storage=tmp_path / "st")
    jid = _leased_render(settings, "someone-else:2:2")
    run_job_in_child(settings.model_dump_json(), jid, "parent:1:1")  # not ours any more: nothing to do
    rec = make_tasks(settings).runner.storage.get_job(jid)
    assert rec["state"] == "running" and rec["lease"]["owner"] == "someone-else:2:2"
