"""Jobs under control, against a real `ibr serve` with its embedded worker: render budgets refused at
submission, renders on a queue of their own (a build never waits behind one), cancel stops a running
job within seconds and removes its files, a large frame's memory is bounded and returned, and deleting
a dataset, its photoset and its job gives the disk back."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.core.config import default_owner
from server.storage import Storage
from tests.server.api.test_photosets import _jpeg
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import Server, follow_events, serve, synth_scene, upload_scene

TOKEN = "job-control-token-0123456789"
OWNER = default_owner(TOKEN)
BUDGET = 320 * 240 * 5000  # pixel-frames per request (IBR_MAX_RENDER_PIXEL_FRAMES)


def _path(frames: int, size: tuple[int, int] = (320, 240)) -> dict[str, Any]:
    return {
        "format": "ibr-camera-path",
        "version": 1,
        "fps": 30,
        "size": list(size),
        "frames": [{"position": [0.002 * i, 0, 0], "quaternion": [1, 0, 0, 0]} for i in range(frames)],
    }


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, Path]]:
    root = tmp_path_factory.mktemp("jobs")
    env = {
        "IBR_RENDER_BACKEND": "gl",
        "IBR_MAX_RENDER_PIXEL_FRAMES": str(BUDGET),
        "IBR_MAX_OWNER_RENDER_PIXEL_FRAMES": str(2 * BUDGET),
        "IBR_REAPER_INTERVAL_S": "1",
    }
    with serve(root / "storage", TOKEN, env=env) as server:
        yield server, root


def _wait_state(c: httpx.Client, jid: str, states: set[str], timeout: float) -> tuple[dict[str, Any], float]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        job = c.get(f"/v1/jobs/{jid}").json()
        if job["state"] in states:
            return job, time.monotonic() - t0
        time.sleep(0.1)
    raise AssertionError(f"job {jid} not in {states} after {timeout} s: {job}")


def _children(pid: int) -> list[int]:
    """Every descendant of `pid` (from /proc)."""
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return 0.0


def test_render_requests_over_the_budgets_are_refused_at_submission(live: tuple[Server, Path]) -> None:
    server, root = live
    did = publish_synthetic_dataset(Storage(root / "storage"), owner=OWNER)
    with server.client() as c:
        r = c.post(f"/v1/datasets/{did}/renders", json={"path": _path(2, size=(4096, 4096))})
        assert r.status_code == 202, r.text  # 33.5 M pixel-frames: under the request budget
        c.delete(f"/v1/jobs/{r.json()['id']}")
        over = c.post(f"/v1/datasets/{did}/renders", json={"path": _path(5001)})
        assert over.status_code == 413 and "pixel-frames" in over.json()["detail"]
        kept = [c.post(f"/v1/datasets/{did}/renders", json={"path": _path(4000)}) for _ in range(3)]
        assert [k.status_code for k in kept[:2]] == [202, 202]
        assert kept[2].status_code == 429 and "wait for them or cancel" in kept[2].json()["detail"]
        for k in kept[:2]:
            assert c.delete(f"/v1/jobs/{k.json()['id']}").status_code == 202


def test_a_build_starts_behind_a_long_render_and_cancel_stops_the_render(live: tuple[Server, Path]) -> None:
    server, root = live
    storage = root / "storage"
    did = publish_synthetic_dataset(Storage(storage), owner=OWNER)
    with server.client() as c:
        render = c.post(f"/v1/datasets/{did}/renders", json={"path": _path(4900)}).json()
        running, _ = _wait_state(c, render["id"], {"running"}, 60)
        partial = storage / "renders" / f".{render['id']}.partial.mp4"
        _wait_for(partial.exists, "the render's partial video")  # frames are being written

        photos = [("files", (f"{k}.jpg", _jpeg(), "image/jpeg")) for k in "ab"]
        ps = c.post("/v1/photosets", files=photos).json()
        build = c.post("/v1/jobs", json={"photoset_id": ps["id"]}).json()
        started, waited = _wait_state(c, build["id"], {"running", "succeeded", "failed"}, 30)
        assert waited <= 10.0, f"the build waited {waited:.1f} s behind a render"
        assert c.get(f"/v1/jobs/{render['id']}").json()["state"] == "running"  # still rendering

        t0 = time.monotonic()
        r = c.delete(f"/v1/jobs/{render['id']}")
        assert r.status_code == 202 and r.json()["state"] == "running"
        cancelled, took = _wait_state(c, render["id"], {"cancelled", "succeeded", "failed"}, 30)
        assert cancelled["state"] == "cancelled" and took <= 5.0, (cancelled["state"], took)
        assert time.monotonic() - t0 <= 5.5
        leftovers = [p.name for p in (storage / "renders").iterdir() if render["id"] in p.name]
        assert leftovers == [] and not (storage / "jobs" / render["id"]).exists()
        assert c.delete(f"/v1/jobs/{render['id']}").status_code == 204  # a finished job is removed
        assert c.get(f"/v1/jobs/{render['id']}").status_code == 404


def _wait_for(condition: Callable[[], bool], what: str, timeout: float = 60) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"no {what} after {timeout} s")


def test_a_4096_frame_stays_under_2_gb_and_gives_the_memory_back(live: tuple[Server, Path]) -> None:
    server, root = live
    did = publish_synthetic_dataset(Storage(root / "storage"), owner=OWNER)
    worker = [p for p in _children(server.proc.pid) if p != server.proc.pid]
    assert worker, "no embedded worker process"
    base = sum(_rss_mb(p) for p in _children(server.proc.pid))
    peak = base
    with server.client() as c:
        job = c.post(f"/v1/datasets/{did}/renders", json={"path": _path(1, size=(4096, 4096))}).json()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 300:
            peak = max(peak, sum(_rss_mb(p) for p in _children(server.proc.pid)))
            state = c.get(f"/v1/jobs/{job['id']}").json()["state"]
            if state in ("succeeded", "failed", "cancelled"):
                break
            time.sleep(0.05)
        assert state == "succeeded", c.get(f"/v1/jobs/{job['id']}").json()
        video = c.get(f"/v1/jobs/{job['id']}/video")
        assert video.status_code == 200 and len(video.content) > 1000
    time.sleep(0.5)
    after = sum(_rss_mb(p) for p in _children(server.proc.pid))
    print(f"worker RSS: base {base:.0f} MB, peak {peak:.0f} MB, after {after:.0f} MB")
    assert peak - base < 2048, f"worker processes grew by {peak - base:.0f} MB (peak {peak:.0f} MB)"
    assert after - base < 100, f"{after - base:.0f} MB still held after the render"


def _tree_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and p.name != "queue.db")


def test_deleting_a_dataset_its_photoset_and_its_job_gives_the_disk_back(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    root = tmp_path_factory.mktemp("reclaim")
    scene = synth_scene(root / "tiny")
    with serve(root / "storage", TOKEN, "--backend", "reference") as server, server.client() as c:
        storage = root / "storage"
        before = _tree_bytes(storage) + _queue_bytes(storage)
        ps = upload_scene(c, scene)
        job = c.post("/v1/jobs", json={"photoset_id": ps["id"]}).json()
        final = follow_events(c, job["id"], timeout=600)[-1]
        assert final["state"] == "succeeded", final["log_tail"][-10:]
        grown = _tree_bytes(storage) + _queue_bytes(storage)
        assert grown - before > 1_000_000  # the build wrote something worth reclaiming
        assert c.delete(f"/v1/datasets/{final['dataset_id']}").status_code == 204
        assert c.delete(f"/v1/photosets/{ps['id']}").status_code == 204
        assert c.delete(f"/v1/jobs/{job['id']}").status_code == 204
        assert not any(job["id"] in p.name for p in storage.rglob("*"))
    # measured once the server has stopped: the queue's SQLite write-ahead log is checkpointed then
    after = _tree_bytes(storage) + _queue_bytes(storage)
    assert after - before <= 1_000_000, f"{after - before} bytes left of {grown - before}"


def _queue_bytes(storage: Path) -> int:
    return sum(p.stat().st_size for p in storage.glob("queue.db*"))
