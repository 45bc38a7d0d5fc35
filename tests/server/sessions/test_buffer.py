"""The newest-pose slot: newer replaces older, skips are counted, take waits."""

from __future__ import annotations

import asyncio

from server.sessions.buffer import NewestSlot


def test_newer_pose_replaces_the_unrendered_one_and_counts_a_skip() -> None:
    async def run() -> None:
        slot: NewestSlot[int] = NewestSlot()
        for i in range(200):
            slot.put(i, float(i), 0.0)
        got = await slot.take(0)
        assert got is not None and got.item == 199
        assert slot.received == 200 and slot.skipped == 199
        assert await slot.take(0.01) is None  # nothing pending: times out

    asyncio.run(run())


def test_take_wakes_when_a_pose_arrives() -> None:
    async def run() -> None:
        slot: NewestSlot[str] = NewestSlot()
        waiter = asyncio.create_task(slot.take(5))
        await asyncio.sleep(0.01)
        slot.put("a", 1.0, 2.0)
        got = await waiter
        assert got is not None and got.item == "a" and got.received_ms == 2.0 and slot.skipped == 0

    asyncio.run(run())
