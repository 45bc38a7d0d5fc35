"""Uploads: accepted photos are listed; every refusal is a 4xx with a detail and stores nothing."""

from __future__ import annotations

import io
import stat
import zipfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.core.config import Settings


def _jpeg(w: int = 320, h: int = 240, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    return cv2.imencode(".jpg", rng.integers(0, 255, (h, w, 3), dtype=np.uint8))[1].tobytes()


def _png() -> bytes:
    return cv2.imencode(".png", np.full((200, 300, 3), 128, np.uint8))[1].tobytes()


@pytest.fixture
def client(settings: Settings) -> TestClient:
    return TestClient(create_app(settings))


def _stored(settings: Settings) -> list[str]:
    return sorted(p.name for p in (Path(settings.storage) / "photosets").iterdir())


def test_photos_upload_and_read_back(client: TestClient, auth: dict[str, Any], settings: Settings) -> None:
    files = [("files", ("a.jpg", _jpeg(), "image/jpeg")), ("files", ("b.png", _png(), "image/png"))]
    r = client.post("/v1/photosets", files=files, data={"name": "street"}, headers=auth)
    assert r.status_code == 201, r.text
    ps = r.json()
    assert ps["name"] == "street" and [f["name"] for f in ps["files"]] == ["a.jpg", "b.png"]
    assert ps["files"][0]["width"] == 320 and ps["files"][1]["format"] == "PNG"
    assert client.get(f"/v1/photosets/{ps['id']}", headers=auth).json() == ps
    assert [p["id"] for p in client.get("/v1/photosets", headers=auth).json()] == [ps["id"]]
    assert client.delete(f"/v1/photosets/{ps['id']}", headers=auth).status_code == 204
    assert client.get(f"/v1/photosets/{ps['id']}", headers=auth).status_code == 404
    assert _stored(settings) == []


def test_zip_upload_with_cameras(client: TestClient, auth: dict[str, Any]) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("scene/images/0000.jpg", _jpeg(seed=1))
        z.writestr("scene/images/0001.jpg", _jpeg(seed=2))
        z.writestr("scene/cameras.json", '{"images": []}')
        z.writestr("__MACOSX/._0000.jpg", b"junk")
        z.writestr("scene/.DS_Store", b"junk")
    r = client.post(
        "/v1/photosets", files=[("files", ("s.zip", buf.getvalue(), "application/zip"))], headers=auth
    )
    assert r.status_code == 201, r.text
    assert [f["name"] for f in r.json()["files"]] == ["0000.jpg", "0001.jpg"] and r.json()["has_cameras"]


def _zip_with(name: str, data: bytes = b"x", symlink: bool = False) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("ok.jpg", _jpeg())
        info = zipfile.ZipInfo(name)
        if symlink:
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
        z.writestr(info, data)
    return buf.getvalue()


@pytest.mark.parametrize(
    ("files", "status", "words"),
    [
        (
            [("files", ("notes.txt", b"hello, not a photo", "text/plain"))],
            415,
            "notes.txt: not a JPEG or PNG",
        ),
        ([("files", ("fake.jpg", b"GIF89a" + b"\0" * 100, "image/jpeg"))], 415, "fake.jpg"),
        (
            [("files", ("a.jpg", _jpeg(), "image/jpeg")), ("files", ("evil.exe", b"MZ\x90\x00", "x/y"))],
            415,
            "evil.exe",
        ),
        ([("files", ("s.zip", _zip_with("../../etc/passwd.jpg"), "application/zip"))], 400, "'..'"),
        ([("files", ("s.zip", _zip_with("/abs/x.jpg"), "application/zip"))], 400, "absolute"),
        (
            [("files", ("s.zip", _zip_with("link.jpg", b"/etc/passwd", symlink=True), "application/zip"))],
            400,
            "symbolic link",
        ),
        ([("files", ("s.zip", b"PK\x03\x04 truncated", "application/zip"))], 415, "not a valid zip"),
        (
            [("files", ("a.jpg", _jpeg(), "image/jpeg")), ("files", ("a.jpg", _jpeg(seed=3), "image/jpeg"))],
            400,
            "two files named",
        ),
        ([("files", ("cameras.json", b"{bad", "application/json"))], 422, "cameras.json"),
    ],
)
def test_refusals_name_the_problem_and_store_nothing(
    client: TestClient, auth: dict[str, Any], settings: Settings, files: list[Any], status: int, words: str
) -> None:
    r = client.post("/v1/photosets", files=files, headers=auth)
    assert r.status_code == status, r.text
    assert words in r.json()["detail"]
    assert _stored(settings) == []


def test_upload_over_the_limit_is_refused(settings: Settings, auth: dict[str, Any]) -> None:
    small = TestClient(create_app(settings.model_copy(update={"max_upload_bytes": 50_000})))
    r = small.post("/v1/photosets", files=[("files", ("a.jpg", _jpeg(640, 480), "image/jpeg"))], headers=auth)
    assert r.status_code == 413 and "limit of 50000 bytes" in r.json()["detail"]
    # chunked (no Content-Length): counted while streaming
    body = _jpeg(640, 480)
    boundary = "xyzboundary"

    def chunks():  # type: ignore[no-untyped-def]
        yield (
            f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="a.jpg"\r\n'
            "Content-Type: image/jpeg\r\n\r\n"
        ).encode()
        for i in range(0, len(body), 8192):
            yield body[i : i + 8192]
        yield f"\r\n--{boundary}--\r\n".encode()

    r = small.post(
        "/v1/photosets",
        content=chunks(),
        headers={**auth, "Content-Type": f"multipart/form-data; boundary={boundary}"},
    )
    assert r.status_code == 413, r.text
    assert _stored(settings) == []


def test_zip_whose_contents_exceed_the_limit_is_refused(settings: Settings, auth: dict[str, Any]) -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("a.jpg", _jpeg())
        z.writestr("zeros.png", b"\0" * 2_000_000)  # compresses to a few KB: a small zip bomb
    small = TestClient(create_app(settings.model_copy(update={"max_upload_bytes": 500_000})))
    r = small.post(
        "/v1/photosets", files=[("files", ("b.zip", buf.getvalue(), "application/zip"))], headers=auth
    )
    assert r.status_code == 413 and "uncompressed" in r.json()["detail"]
    assert _stored(settings) == []


def test_per_token_upload_limit(settings: Settings) -> None:
    s = settings.model_copy(
        update={
            "tokens": Settings(
                tokens='[{"token": "small-token-123", "max_upload_bytes": 1000}, '
                '{"token": "big-token-12345"}]'
            ).tokens
        }
    )
    c = TestClient(create_app(s))
    files = [("files", ("a.jpg", _jpeg(), "image/jpeg"))]
    assert (
        c.post("/v1/photosets", files=files, headers={"Authorization": "Bearer small-token-123"}).status_code
        == 413
    )
    assert (
        c.post("/v1/photosets", files=files, headers={"Authorization": "Bearer big-token-12345"}).status_code
        == 201
    )


def test_no_files_is_a_422(client: TestClient, auth: dict[str, Any]) -> None:
    r = client.post("/v1/photosets", data={"name": "x"}, headers=auth)
    assert r.status_code == 422 and "no 'files' parts" in r.json()["detail"], r.text
