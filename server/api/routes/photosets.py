"""/v1/photosets: upload photos (multipart files or one zip), read and delete them."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response, status
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from proto.rest import Photoset
from server.api.deps import CallerDep, PhotosetId, SettingsDep, StorageDep, WriterDep
from server.owners import Principal, check_visible
from server.storage import NotFoundError, Storage
from server.uploads import PhotosetWriter, UploadError, limited_receive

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
    400: {"description": "unsafe zip entry, bad file name"},
    413: {"description": "over the size or file-count limit"},
    415: {"description": "a file is not a JPEG/PNG image (or not a valid zip)"},
    422: {"description": "no photos"},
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
    """Upload photos. The body is streamed to disk in chunks; on any refusal nothing is stored."""
    limit = settings.upload_limit(caller.spec)
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(413, detail=f"upload of {declared} bytes exceeds the limit of {limit} bytes")
    request._receive = limited_receive(request._receive, limit)  # counts chunked bodies as they stream
    writer = PhotosetWriter(storage, limit, settings.max_upload_files, settings.max_zip_entries)
    try:
        try:
            form = await request.form(
                max_files=settings.max_upload_files + 1, max_fields=20, max_part_size=1024 * 1024
            )
        except UploadError:
            raise
        except Exception as e:  # malformed multipart: the parser's message says where
            raise UploadError(400, f"malformed multipart body: {e}") from e
        try:
            parts = [v for v in form.getlist("files") if isinstance(v, UploadFile)]
            name_field = form.get("name")
            name = name_field if isinstance(name_field, str) else None
            if not parts:
                raise UploadError(422, "no 'files' parts in the multipart body")
            for part in parts:
                await run_in_threadpool(writer.add_file, part.filename or "upload", part.file)
            meta = writer.publish(name, owner=caller.id)
        finally:
            await form.close()
    except UploadError as e:
        writer.discard()
        log.info("upload refused (%d): %s", e.status, e.detail)
        raise HTTPException(e.status, detail=e.detail) from e
    except BaseException:
        writer.discard()
        raise
    log.info("photoset %s: %d photos, %d bytes", meta["id"], len(meta["files"]), meta["total_bytes"])
    return Photoset.model_validate(meta)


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
