"""/v1/photosets: upload photos (multipart files or one zip), read and delete them."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response, status
from starlette.concurrency import run_in_threadpool

from proto.rest import Photoset
from server.api.deps import CallerDep, PhotosetId, SettingsDep, StorageDep, WriterDep
from server.owners import Principal, check_visible
from server.retention import owner_bytes
from server.storage import NotFoundError, Storage
from server.uploads import CHUNK, MultipartUpload, PhotosetWriter, UploadError

log = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/photosets", tags=["photosets"])

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["files"],
                    "properties": {
                        "files": {
                            "type": "array",
                            "items": {"type": "string", "format": "binary"},
                            "description": "JPEG/PNG photos, or one zip of them; optionally a "
                            "cameras.json with known cameras",
                        },
                        "name": {"type": "string", "maxLength": 200},
                    },
                }
            }
        },
    }
}

_ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"description": "malformed multipart body, unsafe zip entry, bad file name"},
    413: {"description": "over the size, file-count, zip-ratio or pixel limit"},
    415: {"description": "a file is not a JPEG/PNG image (or not a valid zip)"},
    422: {"description": "no photos, not multipart, unusable cameras.json"},
}


@router.post(
    "",
    operation_id="create_photoset",
    status_code=status.HTTP_201_CREATED,
    response_model=Photoset,
    openapi_extra=_UPLOAD_BODY,
    responses=_ERRORS,
)
async def create_photoset(
    request: Request, settings: SettingsDep, storage: StorageDep, caller: WriterDep
) -> Photoset:
    """Upload photos. The body is parsed as it streams, each file written straight into a staging folder
    under the storage root; on any refusal nothing is stored."""
    limit = settings.upload_limit(caller.spec)
    if settings.max_owner_bytes is not None:
        left = settings.max_owner_bytes - await run_in_threadpool(owner_bytes, storage, caller.id)
        if left <= 0:
            raise HTTPException(413, detail=f"storage quota of {settings.max_owner_bytes} bytes used up")
        limit = min(limit, left)  # the upload's own limit enforces the rest of the quota
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(413, detail=f"upload of {declared} bytes exceeds the limit of {limit} bytes")
    writer = PhotosetWriter(
        storage,
        limit,
        settings.max_upload_files,
        settings.max_zip_entries,
        max_zip_ratio=settings.max_zip_ratio,
        max_image_pixels=settings.max_image_pixels,
    )
    try:
        upload = MultipartUpload(writer, request.headers.get("content-type", ""))
        await _stream_body(request, upload, limit)
        meta = writer.publish(upload.name, owner=caller.id)
    except UploadError as e:
        writer.discard()
        log.info("upload refused (%d): %s", e.status, e.detail)
        raise HTTPException(e.status, detail=e.detail) from e
    except BaseException:
        writer.discard()
        raise
    log.info("photoset %s: %d photos, %d bytes", meta["id"], len(meta["files"]), meta["total_bytes"])
    return Photoset.model_validate(meta)


async def _stream_body(request: Request, upload: MultipartUpload, limit: int) -> None:
    """Feed the request body to `upload` in batches of about CHUNK bytes (at most CHUNK plus one ASGI
    message in memory), off the event loop since the parser writes files, counting it against `limit`
    as it arrives (bodies without Content-Length included)."""
    seen = 0
    batch = bytearray()
    async for chunk in request.stream():
        seen += len(chunk)
        if seen > limit:
            raise UploadError(413, f"upload exceeds the limit of {limit} bytes")
        batch += chunk
        if len(batch) >= CHUNK:
            await run_in_threadpool(upload.feed, bytes(batch))
            batch.clear()
    await run_in_threadpool(upload.feed, bytes(batch))
    await run_in_threadpool(upload.finish)


@router.get("", operation_id="list_photosets", response_model=list[Photoset])
def list_photosets(storage: StorageDep, caller: CallerDep) -> list[Photoset]:
    """The caller's photosets (every one for an admin), oldest first."""
    out = []
    for d in sorted((storage.root / "photosets").iterdir()):
        if d.is_dir() and not d.name.startswith("."):
            try:
                meta = storage.get_photoset(d.name)
            except (NotFoundError, ValueError):
                continue
            if caller.can_see(meta):
                out.append(Photoset.model_validate(meta))
    return sorted(out, key=lambda p: p.created_ms)


def visible_photoset(storage: Storage, caller: Principal, photoset_id: str) -> dict[str, Any]:
    """The photoset's record; NotFoundError (404) when it is missing or not the caller's."""
    meta = storage.get_photoset(photoset_id)
    check_visible(caller, meta, f"photoset {photoset_id}")
    return meta


@router.get(
    "/{photoset_id}",
    operation_id="get_photoset",
    response_model=Photoset,
    responses={404: {"description": "no such photoset"}},
)
def get_photoset(photoset_id: PhotosetId, storage: StorageDep, caller: CallerDep) -> Photoset:
    return Photoset.model_validate(visible_photoset(storage, caller, photoset_id))


@router.delete(
    "/{photoset_id}",
    operation_id="delete_photoset",
    status_code=204,
    responses={404: {"description": "no such photoset"}},
)
def delete_photoset(photoset_id: PhotosetId, storage: StorageDep, caller: WriterDep) -> Response:
    """Delete the photos (datasets built from them stay)."""
    visible_photoset(storage, caller, photoset_id)
    storage.delete_photoset(photoset_id)
    return Response(status_code=204)
