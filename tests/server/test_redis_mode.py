"""Redis mode: a real redis-server, `ibr serve --workers 0` and two `ibr worker` processes sharing the
storage root. One worker is SIGKILLed mid-job: the job still succeeds (resumed by the other from its
cached stages) and GET /v1/datasets never lists a partial dataset."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from proto.package import read_package
from tests.server.live import REPO_ROOT, redis_server, serve, stop, synth_scene, upload_scene

pytestmark = [pytest.mark.redis, pytest.mark.slow]

TOKEN = "redis-token-abcdefgh"


@pytest.fixture
def redis_url(tmp_path: Path):  # type: ignore[no-untyped-def]
    if not (shutil.which("redis-server") or Path("/usr/bin/redis-server").exists()):
        pytest.skip("redis-server not installed (apt-get install redis-server)")
    proc, port = redis_server(tmp_path)
    try:
        yield f"redis://127.0.0.1:{port}/0"
    finally:
        stop(proc)


def test_killed_worker_mid_job_still_publishes_one_whole_dataset(tmp_path: Path, redis_url: str) -> None:
    scene = synth_scene(tmp_path / "tiny")
    storage = tmp_path / "storage"
    env = {
        "IBR_QUEUE_URL": redis_url,
        "IBR_JOB_LEASE_S": "8",
        "IBR_REAPER_INTERVAL_S": "1",
        "IBR_PART_CLAIM_S": "8",
        "IBR_RENDER_BACKEND": "reference",
    }
    full_env = dict(os.environ, **env)
    workers: list[subprocess.Popen[bytes]] = []
    logs = []
    with serve(storage, TOKEN, "--workers", "0", env=env, log_dir=tmp_path) as server:
        for i in range(2):
            log = open(tmp_path / f"worker{i}.log", "wb")  # noqa: SIM115
            logs.append(log)
            workers.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "cli.main",
                        "worker",
                        "--storage",
                        str(storage),
                        "--workers",
                        "2",
                    ],
                    cwd=REPO_ROOT,
                    env=full_env,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )
        try:
            with server.client() as c:
                pset = upload_scene(c, scene)
                job = c.post("/v1/jobs", json={"photoset_id": pset["id"]}).json()
                killed = None
                deadline = time.monotonic() + 600
                final = None
                while time.monotonic() < deadline:
                    rec = c.get(f"/v1/jobs/{job['id']}").json()
                    for d in c.get("/v1/datasets").json():  # never a partial dataset
                        read_package(storage / "datasets" / d["id"])
                    if killed is None and rec["state"] == "running" and rec["stage"] not in (None, "ingest"):
                        owner = _lease_owner(storage, job["id"])
                        victim = next(w for w in workers if f":{w.pid}:" in owner)  # the coordinator
                        victim.send_signal(signal.SIGKILL)
                        victim.wait(timeout=10)
                        killed = victim.pid
                    if rec["state"] in ("succeeded", "failed"):
                        final = rec
                        break
                    time.sleep(0.3)
                assert killed is not None, "the job finished before a worker could be killed"
                assert final is not None, "job neither succeeded nor failed in time"
                assert final["state"] == "succeeded", (final["error"], final["log_tail"])
                # the coordinator died: another worker took the job over after its lease went stale
                assert final["attempts"] >= 2
                assert any("stopped renewing its lease" in line for line in final["log_tail"]), final[
                    "log_tail"
                ]
                assert any("resuming from cached stages" in line for line in final["log_tail"])
                listed = c.get("/v1/datasets").json()
                assert [d["id"] for d in listed] == [final["dataset_id"]]
                read_package(storage / "datasets" / final["dataset_id"])
                assert not [p for p in (storage / "datasets").iterdir() if p.name.startswith(".tmp-")]
        finally:
            for w in workers:
                stop(w)
            for log in logs:
                log.close()


def _lease_owner(storage: Path, job_id: str) -> str:
    import json

    rec = json.loads((storage / "jobs" / f"{job_id}.json").read_text())
    return str((rec.get("lease") or {}).get("owner", ""))
