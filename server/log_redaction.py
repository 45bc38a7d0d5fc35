"""Keeping access tokens out of the logs."""

from __future__ import annotations

import logging
import re


class RedactTokens(logging.Filter):
    """Masks ``token=…`` in log lines (uvicorn logs websocket URLs with their query string)."""

    _pattern = re.compile(r"(token=|ibr-token\.)[^&\s\"']+")

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "token" in message:
            record.msg, record.args = self._pattern.sub(r"\1***", message), None
        return True
