"""Every route needs a token except /healthz; the OpenAPI document has stable operation ids."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.core.config import Settings

OPERATION_IDS = {
    ("get", "/healthz"): "healthz",
    ("get", "/readyz"): "readyz",
    ("post", "/v1/photosets"): "create_photoset",
    ("get", "/v1/photosets"): "list_photosets",
    ("get", "/v1/photosets/{photoset_id}"): "get_photoset",
    ("delete", "/v1/photosets/{photoset_id}"): "delete_photoset",
    ("post", "/v1/jobs"): "create_job",
    ("get", "/v1/jobs"): "list_jobs",
    ("get", "/v1/jobs/{job_id}"): "get_job",
    ("delete", "/v1/jobs/{job_id}"): "delete_job",
    ("get", "/v1/jobs/{job_id}/events"): "job_events",
    ("get", "/v1/jobs/{job_id}/video"): "get_job_video",
    ("get", "/v1/datasets"): "list_datasets",
    ("get", "/v1/datasets/{dataset_id}"): "get_dataset",
    ("delete", "/v1/datasets/{dataset_id}"): "delete_dataset",
    ("get", "/v1/datasets/{dataset_id}/package"): "get_dataset_package",
    ("get", "/v1/datasets/{dataset_id}/thumbnail"): "get_dataset_thumbnail",
    ("post", "/v1/datasets/{dataset_id}/renders"): "create_render",
    ("post", "/v1/datasets/{dataset_id}/shares"): "create_share",
    ("get", "/v1/datasets/{dataset_id}/shares"): "list_shares",
    ("delete", "/v1/datasets/{dataset_id}/shares/{share_id}"): "delete_share",
}


@pytest.fixture
def client(settings: Settings) -> TestClient:
    return TestClient(create_app(settings))


def test_openapi_is_served_with_stable_operation_ids(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    found = {(m, p): op["operationId"] for p, item in doc["paths"].items() for m, op in item.items()}
    assert found == OPERATION_IDS
    assert "HTTPBearer" in doc["components"]["securitySchemes"]


@pytest.mark.parametrize(("method", "path"), [k for k in OPERATION_IDS if k[1] != "/healthz"])
def test_routes_refuse_requests_without_a_valid_token(client: TestClient, method: str, path: str) -> None:
    url = (
        path.replace("{photoset_id}", "0" * 16)
        .replace("{job_id}", "0" * 16)
        .replace("{dataset_id}", "0" * 16)
        .replace("{share_id}", "0" * 16)
    )
    for headers in ({}, {"Authorization": "Bearer wrong-token-xyz"}, {"Authorization": "Basic abc"}):
        r = client.request(method.upper(), url, headers=headers)
        assert r.status_code == 401, (method, path, r.status_code)
        assert "token" in r.json()["detail"]


def test_healthz_needs_no_token_and_readyz_checks_dependencies(
    client: TestClient, auth: dict[str, Any]
) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz", headers=auth)
    assert ready.status_code == 200 and ready.json()["checks"] == {"storage": "ok", "queue": "ok"}


@pytest.mark.parametrize(
    ("url", "name"),
    [
        ("/v1/datasets/ABC", "dataset_id"),
        ("/v1/jobs/123", "job_id"),
        ("/v1/photosets/0123456789abcdeg", "photoset_id"),  # 16 characters, one not hex
        ("/v1/datasets/0123456789ABCDEF", "dataset_id"),  # ids are lower-case hex
    ],
)
def test_a_malformed_id_is_a_422_naming_the_id_pattern(
    client: TestClient, auth: dict[str, Any], url: str, name: str
) -> None:
    """Ids are checked against their pattern before any storage lookup."""
    r = client.get(url, headers=auth)
    assert r.status_code == 422, r.text
    (error,) = r.json()["detail"]
    assert error["loc"] == ["path", name] and error["type"] == "string_pattern_mismatch", error


def test_an_encoded_slash_in_an_id_matches_no_route(client: TestClient, auth: dict[str, Any]) -> None:
    """`..%2F..%2Fetc` arrives decoded as `../../etc`, several path segments, so no `{id}` route matches:
    the router's own 404, never a lookup of a file called `../../etc` (whose 404 would name the id)."""
    r = client.get("/v1/photosets/..%2F..%2Fetc", headers=auth)
    assert r.status_code == 404 and r.json() == {"detail": "Not Found"}


def test_cors_is_configurable(settings: Settings) -> None:
    c = TestClient(create_app(settings.model_copy(update={"cors_origins": ["http://example.test"]})))
    r = c.options(
        "/v1/datasets", headers={"Origin": "http://example.test", "Access-Control-Request-Method": "GET"}
    )
    assert r.headers.get("access-control-allow-origin") == "http://example.test"
    plain = TestClient(create_app(settings))
    r = plain.options(
        "/v1/datasets", headers={"Origin": "http://example.test", "Access-Control-Request-Method": "GET"}
    )
    assert "access-control-allow-origin" not in r.headers


def test_web_client_is_served_at_root_when_present(settings: Settings, tmp_path: Any) -> None:
    web = tmp_path / "web"
    web.mkdir()
    (web / "index.html").write_text("<html>ibr viewer</html>")
    c = TestClient(create_app(settings.model_copy(update={"web_dir": web})))
    assert "ibr viewer" in c.get("/").text
    assert c.get("/healthz").status_code == 200  # API routes still win
