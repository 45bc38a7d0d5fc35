"""Isolation between owners, against a real `ibr serve`: token B on token A's ids gets 404 on every
route (the OpenAPI document is the list, so a new route is covered the day it is added), A's data is
intact afterwards, an admin sees everything, and a share link reads one dataset and writes nothing."""

from __future__ import annotations

import asyncio
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets

from proto.messages import SUBPROTOCOL, CloseCode, Hello, SceneInfo, parse_server_message
from server.core.config import default_owner
from server.storage import Storage
from tests.server.api.test_photosets import _jpeg
from tests.server.conftest import publish_synthetic_dataset
from tests.server.live import free_port, launch, stop, wait_for_port

TOKEN_A = "owner-a-token-0123456789"
TOKEN_B = "owner-b-token-0123456789"
TOKEN_ADMIN = "admin-token-0123456789"
TOKENS = json.dumps([{"token": TOKEN_A}, {"token": TOKEN_B}, {"token": TOKEN_ADMIN, "admin": True}])
PATH_DOC = {
    "format": "ibr-camera-path",
    "version": 1,
    "fps": 10,
    "frames": [{"position": [0, 0, 0], "quaternion": [1, 0, 0, 0]}],
}


@dataclass
class Live:
    url: str
    port: int

    def client(self, token: str) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {token}"}, timeout=30)

    def ws(self, dataset_id: str, token: str) -> str:
        return f"ws://127.0.0.1:{self.port}/v1/datasets/{dataset_id}/session?token={token}"


@dataclass
class OwnedByA:
    photoset: str
    build_job: str
    render_job: str
    dataset: str
    share: str
    share_secret: str


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Live, Path]]:
    root = tmp_path_factory.mktemp("owners")
    storage = root / "storage"
    port = free_port()
    env = dict(os.environ, IBR_TOKENS=TOKENS, IBR_RENDER_BACKEND="reference")
    # no embedded worker: jobs stay queued, so their records are stable while the routes are probed
    proc = launch(storage, port, env, root / "serve.log", "--workers", "0")
    try:
        wait_for_port(port, 60, proc)
        yield Live(f"http://127.0.0.1:{port}", port), storage
    finally:
        stop(proc)


@pytest.fixture(scope="module")
def owned(live: tuple[Live, Path]) -> OwnedByA:
    server, storage = live
    with server.client(TOKEN_A) as a:
        ps = a.post("/v1/photosets", files=[("files", ("a.jpg", _jpeg(), "image/jpeg"))])
        assert ps.status_code == 201, ps.text
        build = a.post("/v1/jobs", json={"photoset_id": ps.json()["id"]})
        assert build.status_code == 202, build.text
        did = publish_synthetic_dataset(Storage(storage), owner=default_owner(TOKEN_A))
        render = a.post(f"/v1/datasets/{did}/renders", json={"path": PATH_DOC})
        assert render.status_code == 202, render.text
        share = a.post(f"/v1/datasets/{did}/shares")
        assert share.status_code == 201, share.text
    ids = (ps.json()["id"], build.json()["id"], render.json()["id"], did)
    return OwnedByA(*ids, share=share.json()["id"], share_secret=share.json()["secret"])


def _snapshot(server: Live, token: str) -> dict[str, Any]:
    with server.client(token) as c:
        return {
            kind: sorted(x["id"] for x in c.get(f"/v1/{kind}").json())
            for kind in ("photosets", "jobs", "datasets")
        }


def _routes_with_ids(server: Live) -> list[tuple[str, str]]:
    doc = httpx.get(f"{server.url}/openapi.json").json()
    return [(m, p) for p, item in doc["paths"].items() for m in item if "{" in p]


def _fill(path: str, ids: OwnedByA, job: str) -> str:
    return (
        path.replace("{photoset_id}", ids.photoset)
        .replace("{job_id}", job)
        .replace("{dataset_id}", ids.dataset)
        .replace("{share_id}", ids.share)
    )


BODIES: dict[tuple[str, str], dict[str, Any]] = {
    ("post", "/v1/datasets/{dataset_id}/renders"): {"path": PATH_DOC},
}


def test_another_owner_gets_404_on_every_route_and_the_data_is_intact(
    live: tuple[Live, Path], owned: OwnedByA
) -> None:
    server, _ = live
    before = _snapshot(server, TOKEN_A)
    assert before == {
        "photosets": [owned.photoset],
        "jobs": sorted([owned.build_job, owned.render_job]),
        "datasets": [owned.dataset],
    }
    routes = _routes_with_ids(server)
    assert len(routes) >= 12  # every route that takes an id (a shrinking list means a lost route)
    with server.client(TOKEN_B) as b:
        for method, path in routes:
            for job in (owned.build_job, owned.render_job):
                url = _fill(path, owned, job)
                r = b.request(method.upper(), url, json=BODIES.get((method, path)))
                assert r.status_code == 404, (method, url, r.status_code, r.text)
                assert "not found" in r.json()["detail"]
        # the routes without an id in the path: B lists nothing of A's and cannot build A's photos
        assert _snapshot(server, TOKEN_B) == {"photosets": [], "jobs": [], "datasets": []}
        r = b.post("/v1/jobs", json={"photoset_id": owned.photoset})
        assert r.status_code == 404 and "photoset" in r.json()["detail"]
    assert _snapshot(server, TOKEN_A) == before
    with server.client(TOKEN_A) as a:
        assert a.get(f"/v1/datasets/{owned.dataset}/package").status_code == 200
        assert [s["id"] for s in a.get(f"/v1/datasets/{owned.dataset}/shares").json()] == [owned.share]


def test_an_unknown_id_and_a_foreign_id_read_the_same(live: tuple[Live, Path], owned: OwnedByA) -> None:
    server, _ = live
    with server.client(TOKEN_B) as b:
        foreign = b.get(f"/v1/datasets/{owned.dataset}")
        missing = b.get("/v1/datasets/" + "f" * 16)
    assert foreign.status_code == missing.status_code == 404
    assert foreign.json()["detail"].replace(owned.dataset, "ID") == missing.json()["detail"].replace(
        "f" * 16, "ID"
    )


def test_an_admin_sees_every_owner(live: tuple[Live, Path], owned: OwnedByA) -> None:
    server, _ = live
    seen = _snapshot(server, TOKEN_ADMIN)
    assert owned.photoset in seen["photosets"] and owned.dataset in seen["datasets"]
    assert {owned.build_job, owned.render_job} <= set(seen["jobs"])
    with server.client(TOKEN_ADMIN) as admin:
        job = admin.get(f"/v1/jobs/{owned.build_job}").json()
    assert job["owner"] == default_owner(TOKEN_A)


async def _session_outcome(url: str) -> tuple[str, int | None]:
    """("scene", None) when the session opens, ("closed", code) when the server refuses it."""
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
        try:
            await ws.send(Hello(width=64, height=48).model_dump_json())
            first = await asyncio.wait_for(ws.recv(), 30)
        except websockets.ConnectionClosed as e:
            assert e.rcvd is not None
            return "closed", e.rcvd.code
        assert isinstance(parse_server_message(first), SceneInfo)
        return "scene", None


def test_sessions_follow_ownership_and_share_links(live: tuple[Live, Path], owned: OwnedByA) -> None:
    server, _ = live
    assert asyncio.run(_session_outcome(server.ws(owned.dataset, TOKEN_A))) == ("scene", None)
    assert asyncio.run(_session_outcome(server.ws(owned.dataset, TOKEN_B))) == ("closed", CloseCode.NOT_FOUND)
    assert asyncio.run(_session_outcome(server.ws(owned.dataset, owned.share_secret))) == ("scene", None)


def test_a_share_link_reads_one_dataset_and_writes_nothing(live: tuple[Live, Path], owned: OwnedByA) -> None:
    server, storage = live
    other = publish_synthetic_dataset(Storage(storage), owner=default_owner(TOKEN_A))
    with server.client(owned.share_secret) as link:
        assert [d["id"] for d in link.get("/v1/datasets").json()] == [owned.dataset]
        assert link.get(f"/v1/datasets/{owned.dataset}").status_code == 200
        assert link.get(f"/v1/datasets/{owned.dataset}/package").status_code == 200
        assert link.get(f"/v1/datasets/{other}").status_code == 404
        assert link.get("/v1/photosets").json() == [] and link.get("/v1/jobs").json() == []
        for method, url, body in (
            ("DELETE", f"/v1/datasets/{owned.dataset}", None),
            ("POST", f"/v1/datasets/{owned.dataset}/renders", {"path": PATH_DOC}),
            ("POST", f"/v1/datasets/{owned.dataset}/shares", None),
            ("POST", "/v1/jobs", {"photoset_id": owned.photoset}),
        ):
            r = link.request(method, url, json=body)
            assert r.status_code == 403 and "read-only" in r.json()["detail"], (method, url, r.text)
        upload = link.post("/v1/photosets", files=[("files", ("a.jpg", _jpeg(), "image/jpeg"))])
        assert upload.status_code == 403
    with server.client(TOKEN_A) as a:
        assert a.get(f"/v1/datasets/{owned.dataset}").status_code == 200  # nothing was deleted
        secret_b = a.post(f"/v1/datasets/{other}/shares").json()["secret"]
        shares = a.get(f"/v1/datasets/{other}/shares").json()
        assert a.delete(f"/v1/datasets/{other}/shares/{shares[0]['id']}").status_code == 204
    with server.client(secret_b) as revoked:
        assert revoked.get(f"/v1/datasets/{other}").status_code == 401  # revoked at once
    assert asyncio.run(_session_outcome(server.ws(other, secret_b))) == ("closed", CloseCode.UNAUTHORIZED)
