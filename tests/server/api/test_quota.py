"""The per-owner storage quota (IBR_MAX_OWNER_BYTES): uploads past it are refused, other owners are not
affected, and deleting frees the quota again."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from server.app import create_app
from server.core.config import Settings
from tests.server.api.test_photosets import _jpeg


def test_uploads_past_the_owners_quota_are_refused(tmp_path: Path) -> None:
    photo = _jpeg()
    quota = int(len(photo) * 2.5)  # two photos fit, a third does not
    settings = Settings(
        storage=tmp_path / "st",
        tokens="alice-token-0123456789,bob-token-0123456789",
        max_owner_bytes=quota,
        web_dir=tmp_path / "no-web",
    )
    client = TestClient(create_app(settings))
    alice = {"Authorization": "Bearer alice-token-0123456789"}
    bob = {"Authorization": "Bearer bob-token-0123456789"}

    def upload(headers: dict[str, str]) -> tuple[int, str]:
        r = client.post("/v1/photosets", files=[("files", ("a.jpg", photo, "image/jpeg"))], headers=headers)
        return r.status_code, r.json().get("id") or r.json().get("detail", "")

    first, second = upload(alice), upload(alice)
    assert first[0] == second[0] == 201
    refused = upload(alice)
    assert refused[0] == 413 and "limit" in refused[1]  # what is left of the quota is the upload limit
    assert upload(bob)[0] == 201  # another owner's quota is its own
    assert {p["id"] for p in client.get("/v1/photosets", headers=alice).json()} == {first[1], second[1]}
    assert client.delete(f"/v1/photosets/{first[1]}", headers=alice).status_code == 204
    assert upload(alice)[0] == 201  # deleting gave the quota back
    assert upload(alice)[0] == 413


def test_a_used_up_quota_refuses_before_reading_the_body(tmp_path: Path) -> None:
    photo = [("files", ("a.jpg", _jpeg(), "image/jpeg"))]
    alice = {"Authorization": "Bearer alice-token-0123456789"}
    settings = Settings(storage=tmp_path / "st", tokens="alice-token-0123456789", web_dir=tmp_path / "w")
    first = TestClient(create_app(settings)).post("/v1/photosets", files=photo, headers=alice)
    assert first.status_code == 201
    # the operator lowers the quota below what alice already stores
    lowered = TestClient(create_app(settings.model_copy(update={"max_owner_bytes": 1000})))
    r = lowered.post("/v1/photosets", files=photo, headers=alice)
    assert r.status_code == 413 and "quota of 1000 bytes used up" in r.json()["detail"]
