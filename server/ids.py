"""Ids and timestamps of stored things (photosets, jobs, datasets): 16 hex digits, Unix milliseconds."""

from __future__ import annotations

import re
import secrets
import time

from proto.rest import ID_PATTERN

_ID_RE = re.compile(ID_PATTERN)


def new_id() -> str:
    """A fresh random id: 16 lowercase hex digits."""
    return secrets.token_hex(8)


def is_id(value: str) -> bool:
    """Whether `value` is a well-formed id."""
    return _ID_RE.match(value) is not None


def check_id(value: str) -> str:
    """`value` if it is a well-formed id; ValueError otherwise (keeps ids out of path tricks)."""
    if not is_id(value):
        raise ValueError(f"malformed id {value!r} (expected 16 hex digits)")
    return value


def now_ms() -> float:
    """Now as Unix milliseconds, rounded to 0.1 ms."""
    return round(time.time() * 1000.0, 1)
