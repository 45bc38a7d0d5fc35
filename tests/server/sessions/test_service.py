"""The render service: packages load once, are shared, and leave the cache (LRU) only when unused and
over the memory budget; frames are real JPEGs of the requested size."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from proto.cameras import Camera, InvalidPoseError, intrinsics_from_fov
from server.core.config import Settings
from server.sessions.service import DatasetUnavailable, RenderService
from server.storage import Storage
from tests.server.conftest import publish_synthetic_dataset


def test_scenes_are_shared_and_evicted_only_when_unused(settings: Settings) -> None:
    storage = Storage(settings.storage)
    a, b = publish_synthetic_dataset(storage), publish_synthetic_dataset(storage)
    service = RenderService(settings.model_copy(update={"package_cache_bytes": 1}), storage)

    async def run() -> None:
        sa = await service.acquire(a)
        sa2 = await service.acquire(a)
        assert sa is sa2 and sa.nbytes > 0  # one load, shared
        sb = await service.acquire(b)
        assert set(service.loaded()) == {a, b}  # over budget but in use: kept
        service.release(sa)
        assert a in service.loaded()  # still one user
        service.release(sa2)
        assert service.loaded() == [b]  # unused and over budget: evicted
        service.release(sb)
        assert service.loaded() == []

    try:
        asyncio.run(run())
    finally:
        service.close()


def test_render_returns_a_jpeg_of_the_camera_size_and_refuses_bad_cameras(settings: Settings) -> None:
    storage = Storage(settings.storage)
    did = publish_synthetic_dataset(storage)
    service = RenderService(settings, storage)

    async def run() -> None:
        scene = await service.acquire(did)
        cam0 = scene.package.images[2].camera
        cam = Camera(K=intrinsics_from_fov(0.9, 80, 60), R=cam0.R, t=cam0.t, width=80, height=60)
        frame = await service.render(scene, cam, "ours", frozenset(), 80)
        assert frame.jpeg[:2] == b"\xff\xd8" and (frame.width, frame.height) == (80, 60)
        assert frame.render_ms > 0 and frame.cameras_used
        bad = Camera(K=cam.K, R=np.eye(3) * 2.0, t=cam.t, width=80, height=60)
        with pytest.raises(InvalidPoseError):
            await service.render(scene, bad, "ours", frozenset(), 80)
        service.release(scene)

    try:
        asyncio.run(run())
    finally:
        service.close()


def test_missing_package_is_unavailable(settings: Settings, tmp_path: Path) -> None:
    storage = Storage(settings.storage)
    (storage.root / "datasets" / ("a" * 16)).mkdir()
    service = RenderService(settings, storage)
    with pytest.raises(DatasetUnavailable, match="cannot be loaded"):
        asyncio.run(service.acquire("a" * 16))
    service.close()
