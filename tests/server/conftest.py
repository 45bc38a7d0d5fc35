"""Fixtures of the service tests: a storage root with a published dataset (a real package written by
proto.package.write_package from the render tests' synthetic scene) and an app over it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from proto.package import write_package
from server.core.config import Settings, default_owner
from server.ids import new_id, now_ms
from server.storage import Storage
from tests.render.synthetic_scene import make_package

TOKEN = "test-token-0123456789"
TOKEN_OWNER = default_owner(TOKEN)


def publish_synthetic_dataset(
    storage: Storage, width: int = 160, height: int = 120, owner: str | None = TOKEN_OWNER
) -> str:
    """Write the render tests' synthetic package as a published dataset owned by `owner` (default: the
    test token's); returns its id."""
    did = new_id()
    build = storage.root / "jobs" / did / "build"
    build.mkdir(parents=True)
    write_package(
        build, make_package(width=width, height=height), {"format_version": 1, "images": [], "timings": {}}
    )
    storage.publish_dataset(
        did,
        build,
        {
            "id": did,
            "job_id": did,
            "photoset_id": did,
            "name": "synthetic",
            "created_ms": now_ms(),
            "n_images": 5,
            "timings": {},
            "owner": owner,
        },
    )
    return did


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        storage=tmp_path / "storage",
        tokens=TOKEN,
        render_backend="reference",
        web_dir=tmp_path / "no-web",
        stats_interval_s=0.5,
    )


@pytest.fixture
def auth() -> dict[str, Any]:
    return {"Authorization": f"Bearer {TOKEN}"}
