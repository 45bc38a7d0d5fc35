"""The newest-pose slot: a one-element buffer where a newer pose replaces an unrendered older one.

A client that sends 200 poses/s gets frames of its newest pose, not a growing queue (viser's
redundancy key idea). Each replaced pose is counted as skipped.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass
class Pending(Generic[T]):
    """A pose waiting to be rendered, with when it arrived (server monotonic seconds and Unix ms)."""

    item: T
    received_s: float
    received_ms: float


class NewestSlot(Generic[T]):
    """Holds at most one pending item; `put` replaces, `take` waits. Single event loop, not thread-safe."""

    def __init__(self) -> None:
        self._pending: Pending[T] | None = None
        self._event = asyncio.Event()
        self.received = 0
        self.skipped = 0

    def put(self, item: T, received_s: float, received_ms: float) -> bool:
        """Store `item`; returns True when it replaced an older unrendered one (counted as skipped)."""
        replaced = self._pending is not None
        if replaced:
            self.skipped += 1
        self.received += 1
        self._pending = Pending(item, received_s, received_ms)
        self._event.set()
        return replaced

    async def take(self, timeout: float | None = None) -> Pending[T] | None:
        """The pending item (removing it), waiting up to `timeout` seconds (None: forever) for one."""
        if self._pending is None:
            try:
                await asyncio.wait_for(self._event.wait(), timeout)
            except TimeoutError:
                return None
        item, self._pending = self._pending, None
        self._event.clear()
        return item
