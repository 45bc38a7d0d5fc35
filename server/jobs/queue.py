"""The huey instance, from configuration.

Default: `SqliteHuey` in ``<storage>/queue.db`` (one machine; `ibr serve` runs its consumer).
``IBR_QUEUE_URL=redis://host:port/db``: `RedisHuey`, so `ibr worker` consumers on any number of
machines sharing the storage root take jobs from one queue.
"""

from __future__ import annotations

import logging
from pathlib import Path

from huey import Huey, RedisHuey, SqliteHuey

from server.core.config import Settings

log = logging.getLogger(__name__)


RENDER_SUFFIX = "-render"
"""Render jobs go to the queue ``<queue_name>-render``, consumed by threads of their own."""


def make_huey(settings: Settings, suffix: str = "") -> Huey:
    """A huey instance for `settings` (results are not stored: job state lives in the job records);
    `suffix` names a second queue on the same backend (RENDER_SUFFIX)."""
    url = settings.queue_url
    name = settings.queue_name + suffix
    if url:
        if not url.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError(f"IBR_QUEUE_URL must be a redis:// URL, got {url!r}")
        return RedisHuey(name, url=url, results=False)
    root = Path(settings.storage).resolve()
    root.mkdir(parents=True, exist_ok=True)
    return SqliteHuey(name, filename=str(root / "queue.db"), results=False)


def queue_description(settings: Settings) -> str:
    """Human-readable queue location (for logs and /readyz)."""
    if settings.queue_url:
        return f"redis ({settings.queue_url.split('@')[-1]})"
    return f"sqlite ({Path(settings.storage).resolve() / 'queue.db'})"
