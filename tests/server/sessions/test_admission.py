"""Server-wide admission control against a real `ibr serve` (Settings.max_sessions, enforced in
server/api/routes/sessions.py): with the cap reached, more session attempts are refused with
`CloseCode.SERVER_BUSY` and a reason, and they do not slow the sessions that are open.

The measured session renders the same poses over and over, one frame at a time (pose → its frame),
in blocks that alternate between quiet and hammered: a separate process (so that its clients do not
share the measuring event loop) runs 50 refused clients that retry as the web client does. The median
of all hammered frames is compared with the median of all quiet ones.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import statistics
import time
from collections.abc import Iterator
from multiprocessing.synchronize import Event as EventType
from typing import Any

import numpy as np
import pytest
import websockets

from proto.messages import SUBPROTOCOL, CloseCode, Hello, Pose, SceneInfo, decode_frame, parse_server_message
from server.core.config import default_owner
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import Server, serve

pytestmark = pytest.mark.slow

TOKEN = "admission-token-0123456789"
CAP = 2
BLOCKS = 6
FRAMES_PER_BLOCK = 25
"""The session renders BLOCKS blocks of these poses unloaded and BLOCKS hammered, alternately, so that
a drift of the machine's own load (other work on a shared 2-core box) affects both alike; medians of
150 frames each move little with a few slow frames."""
SETTLE_S = 0.3
"""After the hammer is switched on or off: its clients are attempting, or their last attempt is over."""
HAMMERS = 50
"""Refused clients; each tries again HAMMER_PAUSE_S after its refusal."""
HAMMER_PAUSE_S = 1.0
"""The web client's longest reconnect backoff (client/web/js/connection.js MAX_BACKOFF_MS): how often a
refused browser tries again. Each client starts at a random point of it, as browsers do."""
VIEWPORT = (96, 72)
MAX_RATIO = 1.5


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, str]]:
    root = tmp_path_factory.mktemp("admission")
    did = publish_synthetic_dataset(Storage(root / "storage"), owner=default_owner(TOKEN))
    env = {"IBR_MAX_SESSIONS": str(CAP), "IBR_MAX_SESSIONS_PER_TOKEN": "60"}
    with serve(root / "storage", TOKEN, "--workers", "0", "--backend", "reference", env=env) as server:
        yield server, did


async def _attempt(url: str) -> tuple[int | None, str]:
    """One session attempt as a viewer makes it (connect, hello): the close code and reason it gets,
    or (None, "admitted") when the server answered with a SceneInfo."""
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=30) as ws:
        try:
            await ws.send(Hello(width=VIEWPORT[0], height=VIEWPORT[1]).model_dump_json())
            first = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(first, str) and isinstance(parse_server_message(first), SceneInfo):
                return None, "admitted"
            await asyncio.wait_for(ws.recv(), 30)
        except websockets.ConnectionClosed:
            pass
        return ws.close_code, ws.close_reason or ""


async def _hammer_until(url: str, active: EventType, stop: EventType) -> list[list[tuple[int | None, str]]]:
    async def client(offset_s: float) -> list[tuple[int | None, str]]:
        await asyncio.sleep(offset_s)
        got = []
        while not stop.is_set():
            if active.is_set():
                got.append(await _attempt(url))
            await asyncio.sleep(HAMMER_PAUSE_S)
        return got

    offsets = np.random.default_rng(0).uniform(0, HAMMER_PAUSE_S, HAMMERS)
    return list(await asyncio.gather(*(client(float(o)) for o in offsets)))


def _hammer(url: str, started: EventType, active: EventType, stop: EventType, out: Any) -> None:
    """The hammer process: HAMMERS clients attempting sessions while `active`, until `stop`; puts the
    close codes and reasons each client got."""
    started.set()
    out.put(asyncio.run(_hammer_until(url, active, stop)))


def _poses(info: SceneInfo, n: int) -> list[tuple[tuple[float, float, float], tuple[float, ...]]]:
    a, b = np.array(info.cameras[0].position), np.array(info.cameras[-1].position)
    return [
        (tuple(map(float, a + (b - a) * i / (n - 1))), info.initial_pose.quaternion)  # type: ignore[misc]
        for i in range(n)
    ]


async def _run_frames(ws: Any, poses: list[Any], seq0: int) -> list[float]:
    """Latency (ms) of each pose: sent → its frame received; one pose in flight at a time."""
    latencies = []
    for i, (position, quaternion) in enumerate(poses):
        seq = seq0 + i
        sent = time.monotonic()
        pose = Pose(seq=seq, client_time_ms=0.0, position=position, quaternion=quaternion)
        await ws.send(pose.model_dump_json())
        while True:
            msg = await asyncio.wait_for(ws.recv(), 60)
            if isinstance(msg, bytes) and decode_frame(msg)[0].seq == seq:
                break
        latencies.append((time.monotonic() - sent) * 1e3)
    return latencies


async def _drain(ws: Any) -> None:
    """Read (and drop) what the idle session gets, so that its stats never back up."""
    try:
        while True:
            await ws.recv()
    except websockets.ConnectionClosed:
        pass


async def _open(url: str) -> tuple[Any, SceneInfo]:
    ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=2**24)
    await ws.send(Hello(width=VIEWPORT[0], height=VIEWPORT[1], adaptive=False).model_dump_json())
    info = parse_server_message(await asyncio.wait_for(ws.recv(), 60))
    assert isinstance(info, SceneInfo)
    return ws, info


Latencies = list[float]


def _measure(url: str) -> tuple[Latencies, Latencies, list[list[tuple[int | None, str]]]]:
    """Frame latencies of one session without and with the hammer, in alternating blocks, and what
    each hammering client got."""
    ctx = multiprocessing.get_context("spawn")
    started, active, stop, out = ctx.Event(), ctx.Event(), ctx.Event(), ctx.Queue()

    async def run() -> tuple[Latencies, Latencies, list[list[tuple[int | None, str]]]]:
        measured, info = await _open(url)
        idle, _ = await _open(url)  # the cap (2) is reached now
        drain = asyncio.create_task(_drain(idle))
        poses = _poses(info, FRAMES_PER_BLOCK)
        await _run_frames(measured, poses[:10], 0)  # warm-up: the first frames load caches
        hammer = ctx.Process(target=_hammer, args=(url, started, active, stop, out))
        hammer.start()
        unloaded: Latencies = []
        loaded: Latencies = []
        try:
            await asyncio.to_thread(started.wait, 60)
            await asyncio.sleep(1.0)  # the hammer's interpreter has imported everything
            for block in range(2 * BLOCKS):
                hammering = block % 2 == 1
                if hammering:
                    active.set()
                else:
                    active.clear()
                await asyncio.sleep(SETTLE_S)
                latencies = await _run_frames(measured, poses, 100 + block * FRAMES_PER_BLOCK)
                (loaded if hammering else unloaded).extend(latencies)
            stop.set()
            refused = await asyncio.to_thread(out.get, True, 120)
        finally:
            stop.set()
            hammer.join(30)
        await measured.close()
        await idle.close()
        await drain
        return unloaded, loaded, refused

    return asyncio.run(run())


def test_over_the_cap_sessions_are_refused_and_do_not_slow_the_open_ones(live: tuple[Server, str]) -> None:
    server, did = live
    unloaded, loaded, refused = _measure(server.ws_url(did))
    unloaded_ms, loaded_ms = statistics.median(unloaded), statistics.median(loaded)
    attempts = [r for client in refused for r in client]
    print(
        f"median frame latency over {len(unloaded)} + {len(loaded)} frames: unloaded {unloaded_ms:.1f} ms, "
        f"while {len(attempts)} refused attempts hammered {loaded_ms:.1f} ms: "
        f"ratio {loaded_ms / unloaded_ms:.2f}"
    )
    assert len(refused) == HAMMERS and all(refused), "every hammering client made attempts"
    assert {code for code, _ in attempts} == {CloseCode.SERVER_BUSY}, {r for r in attempts}
    assert all(reason.startswith(f"server busy: {CAP} render sessions are open") for _, reason in attempts)
    assert loaded_ms <= MAX_RATIO * unloaded_ms, (unloaded_ms, loaded_ms)


def test_a_closed_session_frees_its_place(live: tuple[Server, str]) -> None:
    server, did = live
    url = server.ws_url(did)

    async def run() -> tuple[tuple[int | None, str], tuple[int | None, str]]:
        first, _ = await _open(url)
        second, _ = await _open(url)
        refused = await _attempt(url)
        await second.close()
        await asyncio.sleep(0.5)  # the server notices the close
        third, _ = await _open(url)  # admitted again
        await third.close()
        await first.close()
        return refused, (third.close_code, third.close_reason or "")

    refused, third = asyncio.run(run())
    assert refused[0] == CloseCode.SERVER_BUSY and "try again later" in refused[1], refused
    assert third[0] == CloseCode.NORMAL, third
