"""The application: a missing photoset, job or dataset is a 404 whose detail names it, on every route."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.core.config import Settings

MISSING = "0123456789abcdef"
PATH = {"path": [{"position": [0, 0, 0], "quaternion": [1, 0, 0, 0]}]}


@pytest.mark.parametrize(
    ("method", "url", "body", "detail"),
    [
        ("get", f"/v1/photosets/{MISSING}", None, f"photoset {MISSING} not found"),
        ("delete", f"/v1/photosets/{MISSING}", None, f"photoset {MISSING} not found"),
        ("post", "/v1/jobs", {"photoset_id": MISSING}, f"photoset {MISSING} not found"),
        ("get", f"/v1/jobs/{MISSING}", None, f"job {MISSING} not found"),
        ("get", f"/v1/jobs/{MISSING}/events", None, f"job {MISSING} not found"),
        ("get", f"/v1/jobs/{MISSING}/video", None, f"job {MISSING} not found"),
        ("get", f"/v1/datasets/{MISSING}", None, f"dataset {MISSING} not found"),
        ("delete", f"/v1/datasets/{MISSING}", None, f"dataset {MISSING} not found"),
        ("get", f"/v1/datasets/{MISSING}/package", None, f"dataset {MISSING} not found"),
        ("get", f"/v1/datasets/{MISSING}/thumbnail", None, f"dataset {MISSING} not found"),
        ("post", f"/v1/datasets/{MISSING}/renders", PATH, f"dataset {MISSING} not found"),
    ],
)
def test_missing_resources_are_404_with_a_detail_naming_them(
    settings: Settings, auth: dict[str, Any], method: str, url: str, body: Any, detail: str
) -> None:
    client = TestClient(create_app(settings))
    r = client.request(method, url, json=body, headers=auth)
    assert r.status_code == 404 and r.json() == {"detail": detail}
    assert r.headers["content-type"] == "application/json"
