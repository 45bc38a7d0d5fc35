"""Job record fields the API and the reaper read: timestamps, progress, the seed tag, the log's
timestamps, leases without an expiry, and the exact moment a lease expires."""

from __future__ import annotations

import re

from server.ids import now_ms
from server.jobs.records import (
    JobRecord,
    append_log,
    cancel_requested,
    lease_is_stale,
    mark_cancelled,
    mark_failed,
    mark_running,
    mark_succeeded,
    new_job_record,
    request_cancel,
)


def _build() -> JobRecord:
    return new_job_record("build", options={"set": []}, photoset_id="fedcba9876543210")


def test_a_new_record_is_stamped_now_and_has_made_no_progress() -> None:
    before = now_ms()
    rec = new_job_record("build", options={"name": "x"}, photoset_id="fedcba9876543210", seed="seed:/s")
    after = now_ms()
    assert before <= rec["created_ms"] == rec["updated_ms"] <= after
    assert rec["progress"] == 0.0 and rec["stage"] is None and rec["attempts"] == 0
    assert rec["started_ms"] is None and rec["finished_ms"] is None and rec["timings"] == {}
    assert rec["seed"] == "seed:/s" and rec["photoset_id"] == "fedcba9876543210"
    assert rec["options"] == {"name": "x"} and rec["kind"] == "build" and rec["log"] == []


def test_log_lines_start_with_the_wall_clock_time() -> None:
    rec = _build()
    append_log(rec, "attempt 2 by host:1:1")
    assert re.fullmatch(r"\d\d:\d\d:\d\d attempt 2 by host:1:1", rec["log"][0]), rec["log"]


def test_a_record_without_a_log_gets_one() -> None:
    rec = _build()
    del rec["log"]  # as written by a version that had no log yet
    append_log(rec, "first")
    assert len(rec["log"]) == 1 and rec["log"][0].endswith(" first")


def test_a_lease_without_an_expiry_counts_as_expired() -> None:
    rec = _build()
    rec["lease"] = {"owner": "host:1:1"}  # type: ignore[typeddict-item]
    assert lease_is_stale(rec)
    assert lease_is_stale(rec, at_ms=0.5)  # expired since the epoch, not since 1 ms after it


def test_a_lease_is_live_up_to_and_including_its_expiry() -> None:
    rec = _build()
    mark_running(rec, "host:1:1", expires_ms=1000.0)
    assert not lease_is_stale(rec, at_ms=999.9)
    assert not lease_is_stale(rec, at_ms=1000.0)
    assert lease_is_stale(rec, at_ms=1000.1)


def test_running_stamps_the_start_once_and_keeps_the_record_keys() -> None:
    rec = _build()
    keys = set(rec)
    before = now_ms()
    mark_running(rec, "host:1:1", expires_ms=2e13)
    assert rec["started_ms"] is not None and before <= rec["started_ms"] <= now_ms()
    assert set(rec) == keys  # transitions write the record's own keys, never new ones
    rec["started_ms"] = 1234.5  # a first attempt long ago
    mark_running(rec, "host:2:2", expires_ms=2e13)
    assert rec["started_ms"] == 1234.5 and rec["lease"] == {"owner": "host:2:2", "expires_ms": 2e13}


def test_finishing_stamps_the_end_and_keeps_the_record_keys() -> None:
    done = _build()
    keys = set(done)
    mark_running(done, "host:1:1", expires_ms=2e13)
    before = now_ms()
    mark_succeeded(done)
    assert done["finished_ms"] is not None and before <= done["finished_ms"] <= now_ms()
    assert set(done) == keys
    assert done["timings"] == {} and done["dataset_id"] is None and done["result"] is None  # none given
    failed = _build()
    mark_failed(failed, "no photos")
    assert failed["finished_ms"] is not None and set(failed) == keys


def test_a_cancelled_job_says_so_in_its_record_and_log() -> None:
    rec = _build()
    mark_running(rec, "host:1:1", expires_ms=2e13)
    keys = set(rec)
    before = now_ms()
    mark_cancelled(rec)
    assert (rec["state"], rec["error"], rec["lease"]) == ("cancelled", "cancelled on request", None)
    assert before <= float(rec["finished_ms"] or 0) <= now_ms() and set(rec) == keys
    assert re.fullmatch(r"\d\d:\d\d:\d\d cancelled on request", rec["log"][-1])


def test_a_repeated_cancel_request_keeps_the_first_time() -> None:
    rec = _build()
    mark_running(rec, "host:1:1", expires_ms=2e13)
    assert not cancel_requested(rec)
    request_cancel(rec)
    first = rec["cancel_requested_ms"]
    rec["cancel_requested_ms"] = first - 5000.0  # asked five seconds ago
    request_cancel(rec)
    assert (
        rec["cancel_requested_ms"] == first - 5000.0 and rec["state"] == "running" and cancel_requested(rec)
    )
    done = _build()
    mark_succeeded(done)
    request_cancel(done)  # too late: nothing changes
    assert done["state"] == "succeeded" and "cancel_requested_ms" not in done
