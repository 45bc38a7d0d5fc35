"""Read deadlines against a real `ibr serve` (server/read_deadlines.py, the session idle timer of
server/sessions/protocol.py): slow clients are cut within their deadline and leave nothing behind.

Short deadlines through IBR_ variables; the clients are raw asyncio sockets (200 of them are cheap).
A client that is not cut gives up on its own after `GIVE_UP_S`, so a regression fails, not hangs.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import websockets

from proto.messages import SUBPROTOCOL, CloseCode, Hello, SceneInfo, StatsRequest, parse_server_message
from server.core.config import default_owner
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import Server, serve

pytestmark = pytest.mark.slow

TOKEN = "deadline-token-0123456789"
HEADER_S = 2.0
BODY_S = 3.0
BODY_MIN_RATE = 1000.0  # bytes/s: a 5 B/s body earns 5 ms per second, a 3 kB/s upload all it needs
BODY_IDLE_S = 1.5
SESSION_IDLE_S = 2.0
MARGIN_S = 1.5
"""Slack on every deadline: 200 connections and a loaded 2-core machine (measured overshoot < 0.3 s)."""
GIVE_UP_S = 10.0
TRICKLE_S = 0.2  # one byte per 0.2 s: 5 B/s
BOUNDARY = "deadlineboundary"

ENV = {
    "IBR_HEADER_TIMEOUT_S": str(HEADER_S),
    "IBR_BODY_TIMEOUT_S": str(BODY_S),
    "IBR_BODY_MIN_RATE_BYTES_S": str(BODY_MIN_RATE),
    "IBR_BODY_IDLE_TIMEOUT_S": str(BODY_IDLE_S),
    "IBR_SESSION_IDLE_TIMEOUT_S": str(SESSION_IDLE_S),
    "IBR_STATS_INTERVAL_S": "0.5",
}


@dataclass
class Live:
    server: Server
    storage: Path
    dataset_id: str


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    root = tmp_path_factory.mktemp("deadlines")
    storage = root / "storage"
    did = publish_synthetic_dataset(Storage(storage), owner=default_owner(TOKEN))
    with serve(storage, TOKEN, "--workers", "0", "--backend", "reference", env=ENV) as server:
        yield Live(server, storage, did)


def _jpeg(size: int = 64) -> bytes:
    rng = np.random.default_rng(0)
    ok, data = cv2.imencode(".jpg", rng.integers(0, 255, (size, size, 3), dtype=np.uint8))
    assert ok
    return data.tobytes()


def _upload_head(token: str | None, content_length: int) -> bytes:
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    return (
        f"POST /v1/photosets HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}"
        f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\n"
        f"Content-Length: {content_length}\r\n\r\n"
    ).encode()


def _multipart(jpeg: bytes) -> bytes:
    return (
        (
            f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="files"; filename="a.jpg"\r\n'
            f"Content-Type: image/jpeg\r\n\r\n"
        ).encode()
        + jpeg
        + f"\r\n--{BOUNDARY}--\r\n".encode()
    )


@dataclass
class Cut:
    after_s: float | None
    """Seconds from the start of the slow part until the server closed; None: never (gave up)."""
    response: bytes


async def _read_to_end(reader: asyncio.StreamReader) -> bytes:
    """Everything the server sends until it closes (a reset after its response keeps the response)."""
    data = b""
    try:
        while chunk := await reader.read(65536):
            data += chunk
    except ConnectionError:
        pass
    return data


async def _trickle(port: int, burst: bytes, slow: bytes) -> Cut:
    """Connect, send `burst` at once, then `slow` at 5 B/s until the server closes the connection."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(burst)
    await writer.drain()
    started = time.monotonic()
    closed = asyncio.create_task(_read_to_end(reader))
    try:
        for i in range(len(slow)):
            if time.monotonic() - started > GIVE_UP_S:
                return Cut(None, b"")
            writer.write(slow[i : i + 1])
            await writer.drain()
            done, _ = await asyncio.wait({closed}, timeout=TRICKLE_S)
            if done:
                break
    except ConnectionError:
        pass  # the server closed while we wrote: the read below sees the end
    try:
        response = await asyncio.wait_for(closed, max(0.1, GIVE_UP_S - (time.monotonic() - started)))
    except TimeoutError:
        return Cut(None, b"")
    finally:
        writer.close()
    return Cut(time.monotonic() - started, response)


def _fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def _staging(storage: Path) -> list[str]:
    root = storage / "photosets"
    return sorted(p.name for p in root.iterdir() if p.name.startswith(".tmp-")) if root.is_dir() else []


def _status(response: bytes) -> int | None:
    return int(response.split(b" ", 2)[1]) if response.startswith(b"HTTP/1.1 ") else None


async def _watch(storage: Path, pid: int, stop: asyncio.Event, seen: dict[str, int]) -> None:
    while not stop.is_set():
        seen["staging"] = max(seen["staging"], len(_staging(storage)))
        seen["fds"] = max(seen["fds"], _fds(pid))
        await asyncio.sleep(0.1)


def test_200_slow_clients_are_cut_within_their_deadlines_and_leave_nothing(live: Live) -> None:
    server = live.server
    with server.client() as c:  # warm up: a normal upload works, lazy imports are loaded
        r = c.post("/v1/photosets", files=[("files", ("w.jpg", _jpeg(), "image/jpeg"))])
        assert r.status_code == 201, r.text
    time.sleep(0.5)
    fds_before = _fds(server.proc.pid)
    headers = b"GET /v1/datasets HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200 + b"\r\n\r\n"
    body = _multipart(_jpeg())
    seen = {"staging": 0, "fds": 0}

    async def run() -> tuple[list[Cut], list[Cut]]:
        stop = asyncio.Event()
        watcher = asyncio.create_task(_watch(live.storage, server.proc.pid, stop, seen))
        slow_headers = [_trickle(server.port, b"", headers) for _ in range(100)]
        slow_bodies = [_trickle(server.port, _upload_head(TOKEN, len(body)), body) for _ in range(100)]
        cuts = await asyncio.gather(*slow_headers, *slow_bodies)
        stop.set()
        await watcher
        return cuts[:100], cuts[100:]

    header_cuts, body_cuts = asyncio.run(run())
    header_s = [c.after_s for c in header_cuts if c.after_s is not None]
    body_s = [c.after_s for c in body_cuts if c.after_s is not None]
    assert len(header_s) == 100, f"{100 - len(header_s)} slow-header connections were never cut"
    assert HEADER_S - 0.5 <= min(header_s) and max(header_s) <= HEADER_S + MARGIN_S, sorted(header_s)
    assert all(_status(c.response) == 408 for c in header_cuts), {c.response[:40] for c in header_cuts}
    assert len(body_s) == 100, f"{100 - len(body_s)} slow-body uploads were never cut"
    assert BODY_S - 0.5 <= min(body_s) and max(body_s) <= BODY_S + MARGIN_S, sorted(body_s)
    assert all(_status(c.response) == 408 for c in body_cuts), {c.response[:40] for c in body_cuts}
    assert b"request body not complete" in body_cuts[0].response
    assert seen["staging"] == 100, "every slow upload had its staging folder while it trickled"
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and (_staging(live.storage) or _fds(server.proc.pid) > fds_before + 3):
        time.sleep(0.1)
    fds_after = _fds(server.proc.pid)
    print(
        f"cut after: headers max {max(header_s):.2f} s (median {statistics.median(header_s):.2f}), "
        f"bodies max {max(body_s):.2f} s (median {statistics.median(body_s):.2f}); "
        f"fds before {fds_before}, peak {seen['fds']}, after {fds_after}; staging peak {seen['staging']}"
    )
    assert _staging(live.storage) == [], "no staging folder is left behind"
    assert seen["fds"] >= fds_before + 150, "the slow connections were open at the same time"
    assert fds_after <= fds_before + 3, (fds_before, fds_after)


def test_a_stalled_body_gets_408_and_an_unread_body_cannot_hold_the_connection(live: Live) -> None:
    port = live.server.port
    body = _multipart(_jpeg())

    async def run() -> tuple[Cut, Cut]:
        stalled = _trickle(port, _upload_head(TOKEN, len(body)) + body[:40], b"")
        # no token: answered 401 at once, without reading the body that goes on trickling
        unread = _trickle(port, _upload_head(None, len(body)), body)
        return tuple(await asyncio.gather(stalled, unread))  # type: ignore[return-value]

    stalled, unread = asyncio.run(run())
    print(f"stalled body cut after {stalled.after_s} s, unread body after {unread.after_s} s")
    assert stalled.after_s is not None and BODY_IDLE_S - 0.3 <= stalled.after_s <= BODY_IDLE_S + MARGIN_S
    assert _status(stalled.response) == 408 and b"no request body bytes for 1.5 s" in stalled.response
    assert unread.after_s is not None and unread.after_s <= BODY_S + MARGIN_S, unread.after_s
    assert _status(unread.response) == 401
    assert _staging(live.storage) == []


def test_an_upload_slower_than_the_base_deadline_but_above_the_minimum_rate_completes(live: Live) -> None:
    body = _multipart(_jpeg(160))
    chunks = [body[i : i + len(body) // 20 + 1] for i in range(0, len(body), len(body) // 20 + 1)]

    async def run() -> tuple[float, bytes]:
        reader, writer = await asyncio.open_connection("127.0.0.1", live.server.port)
        writer.write(_upload_head(TOKEN, len(body)))
        started = time.monotonic()
        for chunk in chunks:  # about 5 s in all, at well over BODY_MIN_RATE
            writer.write(chunk)
            await writer.drain()
            await asyncio.sleep(0.25)
        response = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10)
        writer.close()
        return time.monotonic() - started, response

    took_s, response = asyncio.run(run())
    assert len(body) / took_s > 2 * BODY_MIN_RATE and took_s > BODY_S + 1, (len(body), took_s)
    assert _status(response) == 201, response


def test_an_idle_session_is_closed_with_a_reason_and_an_active_one_is_not(live: Live) -> None:
    url = live.server.ws_url(live.dataset_id)

    async def open_session() -> websockets.ClientConnection:
        ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL])
        await ws.send(Hello(width=64, height=48).model_dump_json())
        assert isinstance(parse_server_message(await asyncio.wait_for(ws.recv(), 30)), SceneInfo)
        return ws

    async def until_closed(ws: websockets.ClientConnection) -> float:
        started = time.monotonic()
        with pytest.raises(websockets.ConnectionClosed):
            while time.monotonic() - started < GIVE_UP_S:
                await asyncio.wait_for(ws.recv(), GIVE_UP_S)  # the stats the server sends do not count
        return time.monotonic() - started

    async def keep_talking(ws: websockets.ClientConnection, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            await ws.send(StatsRequest().model_dump_json())
            await asyncio.sleep(SESSION_IDLE_S / 4)

    async def run() -> tuple[float, websockets.ClientConnection, int | None]:
        idle, active = await open_session(), await open_session()
        idle_s, _ = await asyncio.gather(until_closed(idle), keep_talking(active, 2.5 * SESSION_IDLE_S))
        active_code = active.close_code
        await active.close()
        return idle_s, idle, active_code

    idle_s, idle, active_code = asyncio.run(run())
    print(f"idle session closed after {idle_s:.2f} s: {idle.close_code} {idle.close_reason!r}")
    assert SESSION_IDLE_S - 0.3 <= idle_s <= SESSION_IDLE_S + MARGIN_S, idle_s
    assert idle.close_code == CloseCode.IDLE and "idle" in (idle.close_reason or ""), idle.close_reason
    assert active_code is None, "a session that keeps sending stays open"
