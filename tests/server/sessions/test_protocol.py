"""Session protocol over the in-process websocket (the real-socket path is tests/server/test_e2e.py):
handshake, SceneInfo, frames that answer poses, errors that keep the session, close codes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from proto.messages import (
    SUBPROTOCOL,
    Error,
    FrameHeader,
    Hello,
    Pose,
    SceneInfo,
    SetMode,
    decode_frame,
    parse_server_message,
)
from server.app import create_app
from server.core.config import Settings
from server.storage import Storage
from tests.server.conftest import TOKEN, publish_synthetic_dataset


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[TestClient, str]:
    """One app and dataset for the module (the package loads once: sessions share it)."""
    root = tmp_path_factory.mktemp("sessions")
    s = Settings(
        storage=root / "storage",
        tokens=TOKEN,
        render_backend="reference",
        web_dir=root / "no-web",
        stats_interval_s=0.5,
    )
    did = publish_synthetic_dataset(Storage(s.storage))
    return TestClient(create_app(s)), did


def _url(did: str, token: str = TOKEN) -> str:
    return f"/v1/datasets/{did}/session?token={token}"


def _next_frame(ws: Any) -> tuple[FrameHeader, bytes, list[Any]]:
    texts = []
    while True:
        m = ws.receive()
        if m.get("bytes"):
            h, jpeg = decode_frame(m["bytes"])
            return h, jpeg, texts
        texts.append(parse_server_message(m["text"]))


def _next_error(ws: Any) -> Error:
    while True:
        m = ws.receive()
        if m.get("text"):
            msg = parse_server_message(m["text"])
            if isinstance(msg, Error):
                return msg


def _pose(info: SceneInfo, seq: int, dx: float = 0.0) -> str:
    p = info.initial_pose
    return Pose(
        seq=seq,
        client_time_ms=seq * 10.0,
        position=(p.position[0] + dx, p.position[1], p.position[2]),
        quaternion=p.quaternion,
    ).model_dump_json()


def test_hello_scene_info_and_frames_answer_poses(setup: tuple[TestClient, str]) -> None:
    client, did = setup
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as ws:
        assert ws.accepted_subprotocol == SUBPROTOCOL
        ws.send_text(Hello(width=96, height=72, adaptive=False, quality=90).model_dump_json())
        info = parse_server_message(ws.receive_text())
        assert isinstance(info, SceneInfo)
        assert len(info.cameras) == 5 and info.modes[0] == "ours" and (info.width, info.height) == (96, 72)
        assert all(abs(np.linalg.norm(c.quaternion) - 1) < 1e-6 for c in info.cameras)
        ws.send_text(_pose(info, 1))
        h1, j1, _ = _next_frame(ws)
        ws.send_text(_pose(info, 2, dx=0.4))
        h2, j2, _ = _next_frame(ws)
        assert (h1.seq, h2.seq) == (1, 2) and (h1.width, h1.height) == (96, 72) and h1.quality == 90
        assert h1.client_time_ms == 10.0 and not h1.adaptive and h1.cameras_used
        assert j1[:2] == b"\xff\xd8" and j1 != j2
        ws.send_text(SetMode(mode="nearest").model_dump_json())
        ws.send_text(_pose(info, 3))
        h3, _, _ = _next_frame(ws)
        assert h3.mode == "nearest"


def test_moving_poses_get_reduced_frames_then_a_full_one_at_rest(setup: tuple[TestClient, str]) -> None:
    client, did = setup
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as ws:
        ws.send_text(Hello(width=96, height=72).model_dump_json())
        info = parse_server_message(ws.receive_text())
        assert isinstance(info, SceneInfo)
        for i in range(1, 6):  # back to back: the pose is moving
            ws.send_text(_pose(info, i, dx=0.02 * i))
        headers = []
        while not headers or headers[-1].adaptive or headers[-1].seq != 5:
            headers.append(_next_frame(ws)[0])
        reduced = [h for h in headers if h.adaptive]
        assert reduced and all(h.width < 96 and h.quality < 85 for h in reduced)
        assert headers[-1].seq == 5 and (headers[-1].width, headers[-1].height) == (96, 72)


@pytest.mark.parametrize(
    ("text", "code"),
    [
        ("{oops", "invalid_json"),
        ('{"type": "fly"}', "unknown_type"),
        (
            '{"type": "pose", "seq": 1, "client_time_ms": 0, "position": [NaN, 0, 0], '
            '"quaternion": [1, 0, 0, 0]}',
            "invalid_message",
        ),
        ('{"type": "set_viewport", "width": 100000, "height": 100000}', "invalid_viewport"),
        ('{"type": "set_mode", "mode": "nope"}', "unknown_mode"),
        ('{"type": "hello", "width": 10, "height": 10}', "invalid_message"),
    ],
)
def test_bad_messages_get_an_error_and_the_session_goes_on(
    setup: tuple[TestClient, str], text: str, code: str
) -> None:
    client, did = setup
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as ws:
        ws.send_text(Hello(width=64, height=48, adaptive=False).model_dump_json())
        info = parse_server_message(ws.receive_text())
        assert isinstance(info, SceneInfo)
        ws.send_text(text)
        err = _next_error(ws)
        assert err.code == code and err.message
        ws.send_text(_pose(info, 9))
        assert _next_frame(ws)[0].seq == 9


def test_huge_viewport_in_hello_is_refused_until_a_valid_hello(setup: tuple[TestClient, str]) -> None:
    client, did = setup
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as ws:
        ws.send_text(
            '{"type": "pose", "seq": 1, "client_time_ms": 0, "position": [0,0,0], "quaternion": [1,0,0,0]}'
        )
        assert _next_error(ws).code == "hello_expected"
        ws.send_text(Hello(width=100000, height=100000).model_dump_json())
        err = _next_error(ws)
        assert err.code == "invalid_viewport" and "100000" in err.message
        ws.send_text(Hello(width=64, height=48).model_dump_json())
        assert isinstance(parse_server_message(ws.receive_text()), SceneInfo)


@pytest.mark.parametrize(
    ("hello", "code", "says"),
    [
        (Hello(width=64, height=48, intrinsics=(-1.0, 50.0, 32.0, 24.0)), "invalid_viewport", "focal"),
        (Hello(width=64, height=48, mode="nope"), "unknown_mode", "'nope'"),
    ],
)
def test_an_unusable_hello_gets_the_code_of_its_problem(
    setup: tuple[TestClient, str], hello: Hello, code: str, says: str
) -> None:
    client, did = setup
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as ws:
        ws.send_text(hello.model_dump_json())
        err = _next_error(ws)
        assert err.code == code and says in err.message
        ws.send_text(Hello(width=64, height=48).model_dump_json())
        assert isinstance(parse_server_message(ws.receive_text()), SceneInfo)


def _close_code(
    client: TestClient, url: str, subprotocols: list[str], first: str | None = None
) -> tuple[int, str]:
    with client.websocket_connect(url, subprotocols=subprotocols) as ws:
        if first:
            ws.send_text(first)
        with pytest.raises(WebSocketDisconnect) as e:
            while True:
                ws.receive_text()
    return e.value.code, e.value.reason


def test_close_codes(setup: tuple[TestClient, str]) -> None:
    client, did = setup
    code, reason = _close_code(client, _url(did), ["ibr-v0"])
    assert code == 1002 and "ibr-v1" in reason and "ibr-v0" in reason
    code, reason = _close_code(
        client,
        _url(did),
        [SUBPROTOCOL],
        json.dumps({"type": "hello", "width": 64, "height": 48, "protocol_version": 2}),
    )
    assert code == 1002 and "version 2" in reason
    assert _close_code(client, _url(did, "wrong-token-123"), [SUBPROTOCOL])[0] == 4001
    assert _close_code(client, f"/v1/datasets/{did}/session", [SUBPROTOCOL])[0] == 4001
    assert _close_code(client, _url("0" * 16), [SUBPROTOCOL])[0] == 4004


def test_token_may_travel_as_a_subprotocol(setup: tuple[TestClient, str]) -> None:
    client, did = setup
    with client.websocket_connect(
        f"/v1/datasets/{did}/session", subprotocols=[SUBPROTOCOL, f"ibr-token.{TOKEN}"]
    ) as ws:
        assert ws.accepted_subprotocol == SUBPROTOCOL
        ws.send_text(Hello(width=32, height=24).model_dump_json())
        assert isinstance(parse_server_message(ws.receive_text()), SceneInfo)


def test_per_token_session_limit(settings: Settings) -> None:
    s = settings.model_copy(update={"max_sessions_per_token": 1})
    did = publish_synthetic_dataset(Storage(s.storage))
    client = TestClient(create_app(s))
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as first:
        first.send_text(Hello(width=32, height=24).model_dump_json())
        assert isinstance(parse_server_message(first.receive_text()), SceneInfo)
        assert _close_code(client, _url(did), [SUBPROTOCOL])[0] == 4029
    with client.websocket_connect(_url(did), subprotocols=[SUBPROTOCOL]) as again:  # freed on close
        again.send_text(Hello(width=32, height=24).model_dump_json())
        assert isinstance(parse_server_message(again.receive_text()), SceneInfo)


def test_corrupt_package_closes_with_a_reason(settings: Settings) -> None:
    did = publish_synthetic_dataset(Storage(settings.storage))
    client = TestClient(create_app(settings))
    root = Path(settings.storage) / "datasets" / did
    victim = next(p for p in sorted(root.rglob("*.npy")))
    victim.write_bytes(victim.read_bytes()[:-7] + b"garbage")
    code, reason = _close_code(client, _url(did), [SUBPROTOCOL], Hello(width=32, height=24).model_dump_json())
    assert code == 4503 and "cannot be loaded" in reason
