"""Keeping access tokens and share secrets out of the logs."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from typing import Any

_SECRET = re.compile(
    r"(?P<keep>token=|ibr-token\.|Bearer\s+)[^&#\s\"']+"  # query string, subprotocol, header
    r"|(?P<share>share-[0-9a-f]{16}-)[A-Za-z0-9_\-]+"  # a share secret anywhere (its id is no secret)
)


def redact(text: str) -> str:
    """`text` with token values (``token=…``, ``ibr-token.…``, ``Bearer …``) and the secret part of
    share secrets (``share-<id>-…``) replaced by ``***``."""
    return _SECRET.sub(lambda m: (m.group("keep") or m.group("share")) + "***", text)


def _redact_arg(value: Any) -> Any:
    return redact(value) if isinstance(value, str) else value


class RedactTokens(logging.Filter):
    """Masks secrets in log records (uvicorn logs request and websocket URLs with their query string).

    The message and each string argument are masked separately and the arguments keep their shape
    (tuple or mapping, other types untouched): formatters read them, uvicorn's access formatter
    unpacks the tuple (client, method, path, HTTP version, status).
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_redact_arg(a) for a in record.args)
        elif isinstance(record.args, Mapping):
            record.args = {k: _redact_arg(v) for k, v in record.args.items()}
        color = record.__dict__.get("color_message")
        if isinstance(color, str):
            record.__dict__["color_message"] = redact(color)
        return True
