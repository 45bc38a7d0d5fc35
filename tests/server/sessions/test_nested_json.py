"""Deeply nested JSON on a render session, against a real `ibr serve` over a real websocket: a 60 KB
message of nested brackets (under the 64 KiB cap, far deeper than Python's json recursion) gets an
`error` and the session goes on — before hello it counts as one of the ten bad messages allowed, after
hello the next pose still gets its frame."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from typing import Any

import pytest
import websockets

from proto.messages import (
    MAX_JSON_DEPTH,
    SUBPROTOCOL,
    CloseCode,
    Error,
    Hello,
    Pose,
    SceneInfo,
    decode_frame,
    parse_server_message,
)
from server.core.config import default_owner
from server.sessions.protocol import MAX_BAD_BEFORE_HELLO, MAX_TEXT_BYTES
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import Server, serve

TOKEN = "nested-json-token-0123456789"
NESTED = {
    "arrays": "[" * 60_000,
    "objects": '{"a":' * 12_000,
    "in a hello": '{"type": "hello", "width": 64, "height": 48, "mode": ' + "[" * 59_000,
}
RECEIVE_S = 30.0


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, str]]:
    root = tmp_path_factory.mktemp("nested-json")
    dataset = publish_synthetic_dataset(Storage(root / "storage"), owner=default_owner(TOKEN))
    env = {"IBR_RENDER_BACKEND": "reference", "IBR_STATS_INTERVAL_S": "0.5"}
    with serve(root / "storage", TOKEN, "--workers", "0", env=env, log_dir=root) as server:
        yield server, dataset


async def _next(ws: Any, kind: type, deadline: float) -> Any:
    """The next server message of `kind` (`Error`, `SceneInfo`, or bytes for a frame), skipping stats."""
    while True:
        raw = await asyncio.wait_for(ws.recv(), max(0.01, deadline - time.monotonic()))
        msg = raw if isinstance(raw, bytes) else parse_server_message(raw)
        if isinstance(msg, kind):
            return msg
        assert not isinstance(msg, Error), msg  # an error other than the one awaited


def _assert_depth_error(err: Error) -> None:
    assert err.code == "invalid_message" and f"at most {MAX_JSON_DEPTH} levels" in err.message, err


@pytest.mark.parametrize("shape", list(NESTED))
def test_nested_message_before_hello_is_an_error_then_hello_works(
    live: tuple[Server, str], shape: str
) -> None:
    server, dataset = live
    message = NESTED[shape]
    assert len(message.encode()) <= MAX_TEXT_BYTES

    async def run() -> None:
        deadline = time.monotonic() + RECEIVE_S
        async with websockets.connect(server.ws_url(dataset), subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
            await ws.send(message)
            _assert_depth_error(await _next(ws, Error, deadline))
            await ws.send(Hello(width=64, height=48).model_dump_json())
            info = await _next(ws, SceneInfo, deadline)
            pose = Pose(
                seq=1,
                client_time_ms=1.0,
                position=info.initial_pose.position,
                quaternion=info.initial_pose.quaternion,
            )
            await ws.send(pose.model_dump_json())
            header, jpeg = decode_frame(await _next(ws, bytes, deadline))
            assert header.seq == 1 and jpeg[:2] == b"\xff\xd8"

    asyncio.run(run())


def test_nested_messages_count_as_bad_messages_before_hello(live: tuple[Server, str]) -> None:
    server, dataset = live

    async def run() -> tuple[int, int]:
        deadline = time.monotonic() + RECEIVE_S
        errors = 0
        async with websockets.connect(server.ws_url(dataset), subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
            for _ in range(MAX_BAD_BEFORE_HELLO):
                await ws.send(NESTED["arrays"])
            try:
                while True:
                    _assert_depth_error(await _next(ws, Error, deadline))
                    errors += 1
            except websockets.ConnectionClosed as e:
                assert e.rcvd is not None
                return errors, e.rcvd.code
        raise AssertionError("unreachable")

    assert asyncio.run(run()) == (MAX_BAD_BEFORE_HELLO, CloseCode.HELLO_EXPECTED)


@pytest.mark.parametrize("shape", list(NESTED))
def test_nested_message_after_hello_is_an_error_and_the_next_pose_renders(
    live: tuple[Server, str], shape: str
) -> None:
    server, dataset = live

    async def run() -> None:
        deadline = time.monotonic() + RECEIVE_S
        async with websockets.connect(server.ws_url(dataset), subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
            await ws.send(Hello(width=64, height=48, adaptive=False).model_dump_json())
            info = await _next(ws, SceneInfo, deadline)
            await ws.send(NESTED[shape])
            _assert_depth_error(await _next(ws, Error, deadline))
            pose = Pose(
                seq=7,
                client_time_ms=3.0,
                position=info.initial_pose.position,
                quaternion=info.initial_pose.quaternion,
            )
            await ws.send(pose.model_dump_json())
            header, jpeg = decode_frame(await _next(ws, bytes, deadline))
            assert header.seq == 7 and header.client_time_ms == 3.0 and jpeg[:2] == b"\xff\xd8"

    asyncio.run(run())
