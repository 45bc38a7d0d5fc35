"""A session driven in-process over a memory transport (the websocket route is only a `Transport`): the
Stats it reports (counters, frame rate over the last 2 s, medians, notes), viewport and mode changes
reaching the frames, and the exact size limit of a text message. The renderer is the real reference
backend over the render tests' synthetic package."""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

from proto.messages import (
    Error,
    FrameHeader,
    Hello,
    Pose,
    SceneInfo,
    SetMode,
    SetViewport,
    Stats,
    StatsRequest,
    decode_frame,
    parse_server_message,
)
from server.core.config import Settings
from server.sessions import protocol
from server.sessions.protocol import Session
from server.sessions.service import RenderService
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset

WAIT_S = 10.0


@dataclass
class MemoryTransport:
    """A `Transport` over two queues: what the client sends, and what the server sent."""

    inbox: asyncio.Queue[str | bytes | None] = field(default_factory=asyncio.Queue)
    outbox: asyncio.Queue[tuple[str, Any]] = field(default_factory=asyncio.Queue)

    async def receive(self) -> str | bytes | None:
        return await self.inbox.get()

    async def send_text(self, text: str) -> None:
        await self.outbox.put(("text", parse_server_message(text)))

    async def send_bytes(self, data: bytes) -> None:
        header, jpeg = decode_frame(data)
        await self.outbox.put(("frame", (header, jpeg, time.monotonic())))

    async def close(self, code: int, reason: str) -> None:
        await self.outbox.put(("close", (code, reason)))


@dataclass
class Client:
    t: MemoryTransport
    session: Session
    info: SceneInfo | None = None

    def send(self, message: Any) -> None:
        self.t.inbox.put_nowait(message if isinstance(message, (str, bytes)) else message.model_dump_json())

    async def next(self, kind: type | str) -> Any:
        """The next server message of `kind`: a message class, or "frame" → (header, JPEG, arrival s)."""
        while True:
            tag, value = await asyncio.wait_for(self.t.outbox.get(), WAIT_S)
            if kind == tag or (isinstance(kind, type) and isinstance(value, kind)):
                return value
            assert tag != "close", f"closed {value} while waiting for {kind}"

    async def frame(self, seq: int, dx: float = 0.0, **pose: Any) -> tuple[FrameHeader, float]:
        assert self.info is not None
        p = self.info.initial_pose
        position = (p.position[0] + dx, p.position[1], p.position[2])
        self.send(
            Pose(seq=seq, client_time_ms=seq * 10.0, position=position, quaternion=p.quaternion, **pose)
        )
        header, _, arrived = await self.next("frame")
        assert header.seq == seq
        return header, arrived

    async def stats(self) -> Stats:
        self.send(StatsRequest())
        return await self.next(Stats)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Settings, str]:
    root = tmp_path_factory.mktemp("session-state")
    settings = Settings(storage=root / "st", render_backend="reference", stats_interval_s=3600)
    return settings, publish_synthetic_dataset(Storage(settings.storage))


def _run(dataset: tuple[Settings, str], script: Callable[[Client], Awaitable[None]], **hello: Any) -> None:
    """Open a session, say hello (64×48, not adaptive, unless `hello` says otherwise), run `script`."""
    settings, did = dataset

    async def main() -> None:
        service = RenderService(settings, Storage(settings.storage))
        t = MemoryTransport()
        client = Client(t, Session(t, service, did, settings))
        task = asyncio.create_task(client.session.run())
        try:
            client.send(Hello(**{"width": 64, "height": 48, "adaptive": False, **hello}))
            client.info = await client.next(SceneInfo)
            await script(client)
            t.inbox.put_nowait(None)  # the client leaves
            await asyncio.wait_for(task, WAIT_S)
        finally:
            task.cancel()
            service.close()

    asyncio.run(main())


def test_stats_count_poses_frames_and_errors(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        s = await c.stats()  # before any frame
        assert (s.poses_received, s.frames_sent, s.errors, s.fps) == (0, 0, 0, 0.0)
        assert (s.render_ms_median, s.latency_ms_median, s.notes) == (0.0, 0.0, [])
        assert (s.width, s.height, s.mode) == (64, 48, "ours")
        await c.frame(1)
        s = await c.stats()
        assert (s.poses_received, s.frames_sent, s.fps) == (1, 1, 0.0)  # one frame: no rate yet
        c.send("{oops")
        assert (await c.next(Error)).code == "invalid_json"
        c.send('{"type": "fly"}')
        assert (await c.next(Error)).code == "unknown_type"
        s = await c.stats()
        assert (s.errors, s.poses_received, s.poses_skipped) == (2, 1, 0)

    _run(dataset, script)


def test_the_frame_rate_and_medians_are_those_of_the_frames_sent(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        headers: list[FrameHeader] = []
        arrivals = []
        for seq, gap in ((1, 0.0), (2, 0.1), (3, 0.3)):  # uneven gaps: the first and last frames count
            await asyncio.sleep(gap)
            h, arrived = await c.frame(seq, dx=0.01 * seq)
            headers.append(h)
            arrivals.append(arrived)
        s = await c.stats()
        expected = 2 / (arrivals[-1] - arrivals[0])  # 3 frames (within 2 s): 2 intervals
        assert s.fps == pytest.approx(expected, rel=0.25), (s.fps, expected)
        assert s.frames_sent == 3 and s.poses_received == 3
        render_ms = [h.timings.render_ms for h in headers]
        assert s.render_ms_median == pytest.approx(statistics.median(render_ms), abs=0.011)
        assert s.latency_ms_median >= s.render_ms_median > 0

    _run(dataset, script)


def test_two_frames_give_a_rate(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        _, t1 = await c.frame(1)
        await asyncio.sleep(0.2)
        _, t2 = await c.frame(2, dx=0.02)
        assert (await c.stats()).fps == pytest.approx(1 / (t2 - t1), rel=0.3)

    _run(dataset, script)


def test_frames_carry_the_server_clock(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        before = time.time() * 1000
        h, _ = await c.frame(1)
        after = time.time() * 1000
        assert before <= h.server_received_ms <= h.server_sent_ms <= after + 1

    _run(dataset, script)


@pytest.mark.parametrize(
    ("pose", "noted"),
    [({}, False), ({"eye": "left"}, True), ({"frustum": (-0.5, 0.5, 0.4, -0.4)}, True)],
)
def test_an_off_axis_view_is_rendered_mono_and_noted(
    dataset: tuple[Settings, str], pose: dict[str, Any], noted: bool
) -> None:
    async def script(c: Client) -> None:
        await c.frame(1, **pose)
        notes = (await c.stats()).notes
        assert notes == (["eye/frustum not implemented: rendering the symmetric mono view"] if noted else [])

    _run(dataset, script)


def test_set_viewport_changes_the_frame_size(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        c.send(SetViewport(width=80, height=60, fov_y=0.6))
        h, _ = await c.frame(1)
        assert (h.width, h.height) == (80, 60)
        s = await c.stats()
        assert (s.width, s.height) == (80, 60)

    _run(dataset, script)


def _jpeg_after(dataset: tuple[Settings, str], *messages: Any) -> bytes:
    """The JPEG answering the initial pose, sent after `messages`."""
    out: list[bytes] = []

    async def script(c: Client) -> None:
        for m in messages:
            c.send(m)
        assert c.info is not None
        p = c.info.initial_pose
        c.send(Pose(seq=1, client_time_ms=0.0, position=p.position, quaternion=p.quaternion))
        _, jpeg, _ = await c.next("frame")
        out.append(jpeg)

    _run(dataset, script)
    return out[0]


def test_the_field_of_view_or_intrinsics_of_a_viewport_reach_the_renderer(
    dataset: tuple[Settings, str],
) -> None:
    narrow = _jpeg_after(dataset, SetViewport(width=80, height=60, fov_y=0.6))
    wide = _jpeg_after(dataset, SetViewport(width=80, height=60, fov_y=1.1))
    default = _jpeg_after(dataset, SetViewport(width=80, height=60))  # the middle input's field of view
    pinhole = _jpeg_after(dataset, SetViewport(width=80, height=60, intrinsics=(300.0, 300.0, 39.5, 29.5)))
    assert len({narrow, wide, default, pinhole}) == 4
    assert _jpeg_after(dataset, SetViewport(width=80, height=60, fov_y=0.6)) == narrow  # deterministic


def test_set_mode_changes_quality_and_adaptivity(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        c.send(SetMode(quality=40))
        h, _ = await c.frame(1)
        assert (h.quality, h.adaptive, h.mode) == (40, False, "ours")
        c.send(SetMode(adaptive=True))
        for seq in range(2, 6):  # back to back: moving, so reduced
            c.send(
                Pose(seq=seq, client_time_ms=0.0, position=(0.01 * seq, 0.0, 0.0), quaternion=(1, 0, 0, 0))
            )
        reduced = False
        while True:
            h, _, _ = await c.next("frame")
            reduced |= h.adaptive and h.width < 64
            if h.seq == 5 and not h.adaptive:
                break
        assert reduced and h.quality == 40
        c.send(SetMode(mode="nearest"))
        h, _ = await c.frame(6)
        assert h.mode == "nearest" and (await c.stats()).mode == "nearest"

    _run(dataset, script, quality=90)


def test_a_text_message_of_exactly_64_kib_is_accepted(dataset: tuple[Settings, str]) -> None:
    async def script(c: Client) -> None:
        assert c.info is not None
        p = c.info.initial_pose
        pose = Pose(seq=3, client_time_ms=0.0, position=p.position, quaternion=p.quaternion).model_dump_json()
        padded = pose[:-1] + " " * (protocol.MAX_TEXT_BYTES - len(pose)) + "}"
        assert len(padded) == 64 * 1024
        c.send(padded)
        h, _, _ = await c.next("frame")
        assert h.seq == 3

    _run(dataset, script)


def test_a_renderer_fallback_is_noted(dataset: tuple[Settings, str], monkeypatch: pytest.MonkeyPatch) -> None:
    real = RenderService._render_sync

    def with_fallback(self: RenderService, *args: Any) -> Any:
        frame = real(self, *args)
        frame.stats["error"] = "GL context lost; " + "x" * 200
        return frame

    monkeypatch.setattr(RenderService, "_render_sync", with_fallback)

    async def script(c: Client) -> None:
        await c.frame(1)
        (note,) = (await c.stats()).notes
        assert note == "renderer fallback: " + ("GL context lost; " + "x" * 200)[:100]

    _run(dataset, script)


def test_stats_are_sent_every_interval(dataset: tuple[Settings, str]) -> None:
    settings, did = dataset
    fast = settings.model_copy(update={"stats_interval_s": 0.1})

    async def script(c: Client) -> None:
        t0 = time.monotonic()
        await c.next(Stats)
        await c.next(Stats)
        assert 0.15 <= time.monotonic() - t0 < 1.0

    _run((fast, did), script)
