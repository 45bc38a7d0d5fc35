"""Secrets stay out of the logs and the access log still works (server/log_redaction.py): the filter
with uvicorn's own access formatter, then the log file of a real `ibr serve`."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest
import uvicorn
import websockets
from uvicorn.logging import AccessFormatter

from proto.messages import SUBPROTOCOL, Hello, SceneInfo, parse_server_message
from server.core.config import default_owner
from server.log_redaction import RedactTokens, redact
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import serve

TOKEN = "redact-token-0123456789"
SHARE = "share-0123456789abcdef-Zk_3-x9QvT2mN8pLrS1aB7cD"


@pytest.mark.parametrize(
    ("text", "masked"),
    [
        ("GET /v1/datasets?token=abc.DEF-123&x=1", "GET /v1/datasets?token=***&x=1"),
        (
            '"WebSocket /v1/datasets/a/session?token=abc" [accepted]',
            '"WebSocket /v1/datasets/a/session?token=***" [accepted]',
        ),
        ("offered ibr-v1, ibr-token.abcdef", "offered ibr-v1, ibr-token.***"),
        (f"/?x=1&token={SHARE}#/view/1", "/?x=1&token=***#/view/1"),
        (f"secret {SHARE} used", "secret share-0123456789abcdef-*** used"),
        ("Authorization: Bearer abc123", "Authorization: Bearer ***"),
        ("GET /v1/jobs/0123456789abcdef 200", "GET /v1/jobs/0123456789abcdef 200"),
    ],
)
def test_redact_masks_token_values_and_share_secrets_only(text: str, masked: str) -> None:
    assert redact(text) == masked


def _access_record(path: str, status: int) -> logging.LogRecord:
    """A record as uvicorn's HTTP protocol makes it (httptools_impl.RequestResponseCycle.send)."""
    return logging.LogRecord(
        "uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5000", "GET", path, "1.1", status), None,
    )  # fmt: skip


def test_the_filtered_access_record_formats_with_uvicorns_access_formatter() -> None:
    fmt = uvicorn.config.LOGGING_CONFIG["formatters"]["access"]["fmt"]
    formatter = AccessFormatter(fmt=fmt, use_colors=False)
    record = _access_record(f"/v1/datasets?token=secret-value-1&share={SHARE}", 404)
    assert RedactTokens().filter(record) is True
    line = formatter.format(record)
    assert line == (
        'INFO:     127.0.0.1:5000 - "GET /v1/datasets?token=***&share=share-0123456789abcdef-*** '
        'HTTP/1.1" 404 Not Found'
    )
    assert isinstance(record.args, tuple) and record.args[4] == 404, "the status stays an int"


def test_records_without_secrets_and_mapping_arguments_are_left_working() -> None:
    plain = _access_record("/healthz", 200)
    RedactTokens().filter(plain)
    assert plain.getMessage() == '127.0.0.1:5000 - "GET /healthz HTTP/1.1" 200'
    mapped = logging.LogRecord(
        "x", logging.INFO, __file__, 1, "%(url)s %(n)d", ({"url": "/?token=abc", "n": 3},), None
    )
    RedactTokens().filter(mapped)
    assert mapped.getMessage() == "/?token=*** 3"


@pytest.mark.slow
def test_a_real_server_logs_every_request_with_its_status_and_no_secret(tmp_path: Path) -> None:
    storage = tmp_path / "storage"
    did = publish_synthetic_dataset(Storage(storage), owner=default_owner(TOKEN))
    with serve(storage, TOKEN, "--workers", "0", "--backend", "reference") as server:
        with server.client() as c:
            assert c.get("/v1/datasets", params={"token": TOKEN}).status_code == 200
            assert (
                c.get("/v1/datasets", params={"token": "no"}, headers={"Authorization": ""}).status_code
                == 401
            )
            r = c.post(f"/v1/datasets/{did}/shares")
            assert r.status_code == 201, r.text
            secret = r.json()["secret"]
            assert c.get(f"/v1/datasets/{did}", params={"token": secret}).status_code == 200

        async def session(url: str) -> None:
            async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:
                await ws.send(Hello(width=32, height=24).model_dump_json())
                assert isinstance(parse_server_message(await asyncio.wait_for(ws.recv(), 30)), SceneInfo)

        asyncio.run(session(server.ws_url(did)))
        asyncio.run(session(server.ws_url(did).replace(TOKEN, secret)))
    log = server.log.read_text()  # after the server stopped: its stdout is flushed
    assert "Logging error" not in log and "Traceback" not in log, log[-3000:]
    share_id, share_secret = secret[len("share-") : len("share-") + 16], secret[len("share-") + 17 :]
    assert TOKEN not in log and share_secret not in log
    assert '"GET /v1/datasets?token=*** HTTP/1.1" 200 OK' in log
    assert '"GET /v1/datasets?token=*** HTTP/1.1" 401 Unauthorized' in log
    assert f'POST /v1/datasets/{did}/shares HTTP/1.1" 201 Created' in log
    assert f'"GET /v1/datasets/{did}?token=*** HTTP/1.1" 200 OK' in log, share_id
    assert log.count(f'"WebSocket /v1/datasets/{did}/session?token=***" [accepted]') == 2, log[-3000:]
