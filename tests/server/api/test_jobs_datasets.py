"""Jobs and datasets through the API (queue without a consumer: jobs stay queued here; the build
itself is exercised end to end in tests/server/test_e2e.py)."""

from __future__ import annotations

import io
import zipfile
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.core.config import Settings
from server.storage import Storage
from tests.server.api.test_photosets import _jpeg
from tests.server.conftest import publish_synthetic_dataset


@pytest.fixture
def client(settings: Settings) -> TestClient:
    return TestClient(create_app(settings))


def test_job_is_accepted_and_reported_queued(client: TestClient, auth: dict[str, Any]) -> None:
    ps = client.post(
        "/v1/photosets", files=[("files", ("a.jpg", _jpeg(), "image/jpeg"))], headers=auth
    ).json()
    r = client.post(
        "/v1/jobs",
        json={"photoset_id": ps["id"], "options": {"set": ["superpixels.region_size=30"]}},
        headers=auth,
    )
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["state"] == "queued" and job["progress"] == 0.0 and job["kind"] == "build"
    got = client.get(f"/v1/jobs/{job['id']}", headers=auth).json()
    assert got["id"] == job["id"] and got["state"] == "queued" and got["log_tail"] == []
    assert [j["id"] for j in client.get("/v1/jobs", headers=auth).json()] == [job["id"]]


def test_job_refusals(client: TestClient, auth: dict[str, Any]) -> None:
    r = client.post("/v1/jobs", json={"photoset_id": "0" * 16}, headers=auth)
    assert r.status_code == 404 and "photoset" in r.json()["detail"]
    ps = client.post(
        "/v1/photosets", files=[("files", ("a.jpg", _jpeg(), "image/jpeg"))], headers=auth
    ).json()
    r = client.post(
        "/v1/jobs", json={"photoset_id": ps["id"], "options": {"set": ["nosuchstage.x=1"]}}, headers=auth
    )
    assert r.status_code == 422 and "STAGE.FIELD" in r.json()["detail"]
    r = client.post("/v1/jobs", json={"photoset_id": ps["id"], "options": {"bogus": 1}}, headers=auth)
    assert r.status_code == 422
    assert client.get("/v1/jobs/" + "0" * 16, headers=auth).status_code == 404


def test_events_of_a_finished_job_end_at_once(
    client: TestClient, auth: dict[str, Any], settings: Settings
) -> None:
    ps = client.post(
        "/v1/photosets", files=[("files", ("a.jpg", _jpeg(), "image/jpeg"))], headers=auth
    ).json()
    job = client.post("/v1/jobs", json={"photoset_id": ps["id"]}, headers=auth).json()
    Storage(settings.storage).update_job(job["id"], lambda r: r.update(state="failed", error="boom"))
    with client.stream("GET", f"/v1/jobs/{job['id']}/events", headers=auth) as s:
        text = "".join(s.iter_text())
    assert text.startswith("event: end\ndata: ") and '"error":"boom"' in text


def test_datasets_list_get_package_delete(
    client: TestClient, auth: dict[str, Any], settings: Settings
) -> None:
    storage = Storage(settings.storage)
    did = publish_synthetic_dataset(storage)
    (storage.root / "datasets" / ".tmp-0123456789abcdef").mkdir()  # a publish in progress is never listed
    listed = client.get("/v1/datasets", headers=auth).json()
    assert [d["id"] for d in listed] == [did]
    assert listed[0]["session_url"] == f"/v1/datasets/{did}/session"
    assert client.get(f"/v1/datasets/{did}", headers=auth).json()["name"] == "synthetic"
    pkg = client.get(f"/v1/datasets/{did}/package", headers=auth)
    assert pkg.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(pkg.content))
    assert z.testzip() is None and "manifest.json" in z.namelist()
    assert client.get(f"/v1/datasets/{did}/thumbnail", headers=auth).status_code == 404  # none written
    assert client.delete(f"/v1/datasets/{did}", headers=auth).status_code == 204
    assert client.get("/v1/datasets", headers=auth).json() == []
    assert client.delete(f"/v1/datasets/{did}", headers=auth).status_code == 404


def test_render_request_becomes_a_job(client: TestClient, auth: dict[str, Any], settings: Settings) -> None:
    did = publish_synthetic_dataset(Storage(settings.storage))
    for bad in (
        {"path": {}},
        {"path": {"frames": []}},
        {"path": [{"position": [0, 0], "quaternion": [1, 0, 0, 0]}]},
        {"path": [{"position": [0, 0, 0], "quaternion": [0, 0, 0, 0]}]},
        {"path": [{"position": [0, 0, 0], "quaternion": [1, 0, 0, 0]}], "width": 64},
    ):
        r = client.post(f"/v1/datasets/{did}/renders", json=bad, headers=auth)
        assert r.status_code == 422, (bad, r.text)
    path = {
        "format": "ibr-camera-path",
        "version": 1,
        "fps": 10,
        "frames": [{"position": [0, 0, 0], "quaternion": [1, 0, 0, 0]}],
    }
    r = client.post(f"/v1/datasets/{did}/renders", json={"path": path}, headers=auth)
    assert r.status_code == 202 and r.json()["kind"] == "render" and r.json()["dataset_id"] == did
    assert (
        client.post("/v1/datasets/" + "0" * 16 + "/renders", json={"path": path}, headers=auth).status_code
        == 404
    )
    assert client.get(f"/v1/jobs/{r.json()['id']}/video", headers=auth).status_code == 409
