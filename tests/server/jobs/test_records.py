"""Job records: the stored JSON keeps its keys, records of older versions load, transitions."""

from __future__ import annotations

import json
from pathlib import Path
from typing import get_args

from proto.rest import JobState
from server.api.routes.jobs import job_view
from server.jobs.records import (
    TERMINAL_STATES,
    append_log,
    is_terminal,
    lease_is_stale,
    lease_owner,
    mark_failed,
    mark_requeued,
    mark_running,
    mark_succeeded,
    new_job_record,
)
from server.storage import Storage

# A succeeded seed build as the previous version of the service wrote it to ROOT/jobs/<id>.json.
OLD_RECORD = {
    "id": "0123456789abcdef",
    "kind": "build",
    "state": "succeeded",
    "stage": "done",
    "progress": 1.0,
    "timings": {"sfm": 1.5},
    "error": None,
    "log": ["12:00:00 attempt 2 by host:1:1 (resuming from cached stages)"],
    "attempts": 2,
    "lease": None,
    "created_ms": 1700000000000.0,
    "updated_ms": 1700000005000.0,
    "started_ms": 1700000000100.0,
    "finished_ms": 1700000005000.0,
    "dataset_id": "0123456789abcdef",
    "result": None,
    "photoset_id": "fedcba9876543210",
    "options": {"use_known_cameras": True, "set": [], "name": "street"},
    "seed": "seed:/scenes/street",
}

STORED_KEYS = {
    "id", "kind", "state", "stage", "progress", "timings", "error", "log", "attempts", "lease",
    "created_ms", "updated_ms", "started_ms", "finished_ms", "dataset_id", "result", "options",
}  # fmt: skip


def test_a_record_of_the_previous_version_loads_and_keeps_every_key(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    storage.job_path(OLD_RECORD["id"]).write_text(json.dumps(OLD_RECORD, indent=1))
    rec = storage.get_job(OLD_RECORD["id"])
    view = job_view(storage, rec)
    assert (view.state, view.kind, view.attempts, view.photoset_id) == (
        "succeeded",
        "build",
        2,
        "fedcba9876543210",
    )
    assert is_terminal(rec) and [r["id"] for r in storage.list_jobs()] == [OLD_RECORD["id"]]
    storage.update_job(rec["id"], lambda r: append_log(r, "looked at"))
    again = json.loads(storage.job_path(rec["id"]).read_text())
    assert set(again) == set(OLD_RECORD) and again["seed"] == OLD_RECORD["seed"]
    assert again["log"][-1].endswith("looked at") and again["updated_ms"] > OLD_RECORD["updated_ms"]


def test_new_records_store_the_keys_the_service_always_stored() -> None:
    build = new_job_record("build", options={"set": []}, photoset_id="fedcba9876543210", seed="seed:/x")
    render = new_job_record("render", options={"path": []}, dataset_id="0123456789abcdef")
    assert set(build) == STORED_KEYS | {"photoset_id", "seed"}
    assert set(render) == STORED_KEYS and render["dataset_id"] == "0123456789abcdef"
    assert build["state"] == render["state"] == "queued" and build["id"] != render["id"]
    assert json.loads(json.dumps(build)) == build


def test_terminal_states_are_wire_states() -> None:
    assert TERMINAL_STATES == {"succeeded", "failed", "cancelled"}
    assert TERMINAL_STATES < set(get_args(JobState))


def test_a_job_runs_is_requeued_then_fails_with_its_log() -> None:
    rec = new_job_record("build", options={}, photoset_id="fedcba9876543210")
    assert lease_is_stale(rec) and lease_owner(rec) is None
    mark_running(rec, "host:1:1", expires_ms=2e13)
    assert rec["state"] == "running" and lease_owner(rec) == "host:1:1" and not lease_is_stale(rec)
    assert lease_is_stale(rec, at_ms=3e13)
    started = rec["started_ms"]
    mark_requeued(rec, error="OSError: disk full")
    assert (rec["state"], rec["lease"], rec["error"]) == ("queued", None, "OSError: disk full")
    mark_running(rec, "host:2:2", expires_ms=2e13)
    assert rec["started_ms"] == started  # the job's start, not the attempt's
    mark_failed(rec, "gave up")
    assert is_terminal(rec) and rec["error"] == "gave up" and rec["finished_ms"] and rec["lease"] is None
    assert rec["log"][-1].endswith("failed: gave up")


def test_success_names_what_the_job_produced() -> None:
    build = new_job_record("build", options={}, photoset_id="fedcba9876543210")
    mark_running(build, "host:1:1", expires_ms=2e13)
    mark_succeeded(build, timings={"sfm": 2.0}, dataset_id=build["id"])
    assert (build["state"], build["stage"], build["progress"]) == ("succeeded", "done", 1.0)
    assert build["lease"] is None and build["error"] is None
    assert build["dataset_id"] == build["id"] and build["timings"] == {"sfm": 2.0} and build["result"] is None
    render = new_job_record("render", options={}, dataset_id="0123456789abcdef")
    mark_succeeded(render, result={"frames": 3, "fps": 10.0})
    assert render["result"] == {"frames": 3, "fps": 10.0} and render["dataset_id"] == "0123456789abcdef"


def test_the_log_keeps_its_tail() -> None:
    rec = new_job_record("build", options={})
    for i in range(100):
        append_log(rec, f"line {i}")
    assert len(rec["log"]) == 40 and rec["log"][-1].endswith("line 99")
