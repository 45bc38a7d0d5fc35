"""An upload streamed in chunks through a real socket (uvicorn on a free loopback port, in this process):
the body is counted chunk by chunk as it arrives, so a chunked upload without Content-Length is refused
at the limit, and one at the limit is taken. TestClient hands the app the whole body at once, so only a
real server shows the counting."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import uvicorn

from server.app import create_app
from server.core.config import Settings
from tests.server.live import free_port

BOUNDARY = "stream-boundary-42"


def _body() -> bytes:
    photo = cv2.imencode(".jpg", np.full((120, 160, 3), 90, np.uint8))[1].tobytes() + bytes(200_000)
    head = (
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="files"; filename="a.jpg"\r\n'
        "Content-Type: image/jpeg\r\n\r\n"
    ).encode()
    return head + photo + f"\r\n--{BOUNDARY}--\r\n".encode()


@pytest.fixture
def serve(settings: Settings) -> Iterator[Any]:
    """serve(limit) → base URL of the app with that upload limit, on a real socket."""
    servers: list[tuple[uvicorn.Server, threading.Thread]] = []

    def start(limit: int) -> str:
        port = free_port()
        app = create_app(settings.model_copy(update={"max_upload_bytes": limit}))
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 10
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.started, "uvicorn did not start"
        servers.append((server, thread))
        return f"http://127.0.0.1:{port}"

    yield start
    for server, thread in servers:
        server.should_exit = True
        thread.join(10)


def _post_in_chunks(url: str, auth: dict[str, Any], body: bytes, chunk: int = 16_384) -> httpx.Response:
    def chunks() -> Iterator[bytes]:
        for i in range(0, len(body), chunk):
            yield body[i : i + chunk]

    headers = {**auth, "Content-Type": f"multipart/form-data; boundary={BOUNDARY}"}
    with httpx.Client(timeout=30) as client:
        return client.post(f"{url}/v1/photosets", content=chunks(), headers=headers)  # chunked: no length


def test_a_chunked_upload_is_counted_as_it_streams(serve: Any, auth: dict[str, Any]) -> None:
    body = _body()
    r = _post_in_chunks(serve(len(body) - 1), auth, body)
    assert r.status_code == 413, r.text
    assert r.json()["detail"] == f"upload exceeds the limit of {len(body) - 1} bytes"


def test_a_chunked_upload_at_the_limit_is_taken(serve: Any, auth: dict[str, Any]) -> None:
    body = _body()
    r = _post_in_chunks(serve(len(body)), auth, body)
    assert r.status_code == 201, r.text
    assert [f["name"] for f in r.json()["files"]] == ["a.jpg"]
