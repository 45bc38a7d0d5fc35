"""Wire messages: parsing, refusals with their error codes, the binary frame layout."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from proto.cameras import Camera
from proto.messages import (
    SUBPROTOCOL,
    FrameHeader,
    Hello,
    MessageError,
    PassTimings,
    Pose,
    SetViewport,
    decode_frame,
    encode_frame,
    parse_client_message,
)


def _pose(**kw: object) -> str:
    doc = {
        "type": "pose",
        "seq": 3,
        "client_time_ms": 12.5,
        "position": [1, 2, 3],
        "quaternion": [1, 0, 0, 0],
    }
    doc.update(kw)
    return json.dumps(doc)


def test_subprotocol_names_the_version() -> None:
    assert SUBPROTOCOL == "ibr-v1"


def test_pose_round_trips_and_keeps_the_convention_fields() -> None:
    p = parse_client_message(_pose())
    assert isinstance(p, Pose)
    assert p.position == (1.0, 2.0, 3.0) and p.quaternion == (1.0, 0.0, 0.0, 0.0) and p.eye == "mono"
    assert parse_client_message(p.model_dump_json()) == p


def test_a_pose_is_camera_to_world_with_opencv_axes() -> None:
    """What the server renders for a pose (it builds the camera with `Camera.from_pose`, as here): the
    position is the camera centre and the quaternion turns camera axes into world axes, +x right, +y
    down, +z forward. Known answer: a quarter turn about world +y, so the camera looks along world +x."""
    half = math.sqrt(0.5)
    pose = parse_client_message(_pose(position=[1, 2, 3], quaternion=[half, 0, half, 0]))
    assert isinstance(pose, Pose)
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    cam = Camera.from_pose(K, np.array(pose.position), pose.quaternion, 100, 80)
    np.testing.assert_allclose(cam.center, [1, 2, 3], atol=1e-12)
    ahead, below, right = np.array([[3.0, 2, 3], [3.0, 2.5, 3], [3.0, 2, 2.5]])  # world +x, +y, −z
    uv, depth = cam.project(np.stack([ahead, below, right]))
    np.testing.assert_allclose(depth, [2, 2, 2], atol=1e-12)
    np.testing.assert_allclose(uv[0], [50, 40], atol=1e-9)  # straight ahead: the principal point
    np.testing.assert_allclose(uv[1], [50, 40 + 100 * 0.25], atol=1e-9)  # world +y is image down
    np.testing.assert_allclose(uv[2], [50 + 100 * 0.25, 40], atol=1e-9)  # world −z is image right


@pytest.mark.parametrize(
    ("text", "code"),
    [
        ("{not json", "invalid_json"),
        ("[1, 2]", "invalid_message"),
        ('{"type": "teleport"}', "unknown_type"),
        ('{"seq": 1}', "unknown_type"),
        (_pose(position=[1, 2]), "invalid_message"),
        (_pose(quaternion=[0, 0, 0, 0]), "invalid_message"),
        (_pose(seq=-1), "invalid_message"),
        (_pose(extra=1), "invalid_message"),
        (
            '{"type": "pose", "seq": 1, "client_time_ms": 0, "position": [NaN, 0, 0], '
            '"quaternion": [1,0,0,0]}',
            "invalid_message",
        ),
        (
            '{"type": "pose", "seq": 1, "client_time_ms": 0, "position": [Infinity, 0, 0], '
            '"quaternion": [1,0,0,0]}',
            "invalid_message",
        ),
        (
            '{"type": "pose", "seq": 1, "client_time_ms": 0, "position": [1e999, 0, 0], '
            '"quaternion": [1,0,0,0]}',
            "invalid_message",
        ),
        ('{"type": "hello", "width": 0, "height": 10}', "invalid_message"),
        ('{"type": "hello", "width": 10, "height": 10, "fov_y": 4}', "invalid_message"),
    ],
)
def test_bad_messages_are_refused_with_a_code(text: str, code: str) -> None:
    with pytest.raises(MessageError) as e:
        parse_client_message(text)
    assert e.value.code == code and str(e.value)


def test_hello_and_set_viewport_parse() -> None:
    h = parse_client_message('{"type": "hello", "width": 640, "height": 480, "fov_y": 1.0}')
    assert isinstance(h, Hello) and h.protocol_version == 1 and h.mode == "ours"
    v = parse_client_message('{"type": "set_viewport", "width": 100000, "height": 100000}')
    assert isinstance(v, SetViewport)  # size limits are the server's (an Error), not the schema's


def _header(seq: int = 7) -> FrameHeader:
    return FrameHeader(
        seq=seq,
        client_time_ms=1.0,
        width=4,
        height=2,
        quality=80,
        adaptive=False,
        mode="ours",
        cameras_used=[0, 2],
        timings=PassTimings(render_ms=1, encode_ms=2, queue_ms=0, passes={"warp": 0.5}),
        server_received_ms=10,
        server_sent_ms=11,
    )


def test_frame_is_length_prefixed_json_then_jpeg() -> None:
    jpeg = b"\xff\xd8fake-jpeg\xff\xd9"
    data = encode_frame(_header(), jpeg)
    (n,) = struct.unpack_from("<I", data)
    assert json.loads(data[4 : 4 + n])["type"] == "frame"
    assert data[4 + n :] == jpeg
    header, body = decode_frame(data)
    assert header == _header() and body == jpeg


@given(st.binary(max_size=64))
def test_decode_frame_rejects_garbage_without_crashing(data: bytes) -> None:
    """Random bytes are either refused with ValueError or decode to a header whose length fits."""
    try:
        header, body = decode_frame(data)
    except ValueError:
        return
    (n,) = struct.unpack_from("<I", data)
    assert isinstance(header, FrameHeader) and len(body) == len(data) - 4 - n
