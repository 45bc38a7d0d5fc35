"""/v1/datasets: published datasets, their package (zip stream), thumbnail, and camera-path renders."""

from __future__ import annotations

import logging
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Response, status
from fastapi.responses import FileResponse, StreamingResponse

from proto.rest import Dataset, Job, RenderCreate
from server.api.deps import CallerDep, DatasetId, SettingsDep, StorageDep, TasksDep, WriterDep
from server.api.routes.jobs import job_view
from server.jobs.records import new_job_record
from server.owners import Principal, check_visible
from server.render_requests import (
    RenderBudgetError,
    RenderPathError,
    check_render_budget,
    check_render_request,
    dataset_frame_size,
)
from server.storage import Storage

log = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/datasets", tags=["datasets"])

THUMBNAIL_NAME = "thumbnail.jpg"


def dataset_view(meta: dict[str, Any]) -> Dataset:
    did = meta["id"]
    return Dataset(
        id=did,
        name=str(meta.get("name") or did),
        job_id=meta.get("job_id", did),
        photoset_id=meta.get("photoset_id", ""),
        created_ms=float(meta.get("created_ms", 0)),
        n_images=int(meta.get("n_images", 0)),
        timings={k: float(v) for k, v in (meta.get("timings") or {}).items() if isinstance(v, (int, float))},
        thumbnail_url=f"/v1/datasets/{did}/thumbnail",
        session_url=f"/v1/datasets/{did}/session",
        owner=meta.get("owner"),
    )


_404: dict[int | str, dict[str, Any]] = {404: {"description": "no such dataset"}}


@router.get("", operation_id="list_datasets", response_model=list[Dataset])
def list_datasets(storage: StorageDep, caller: CallerDep) -> list[Dataset]:
    """The caller's published datasets (every one for an admin; a share link's one), oldest first.
    Datasets being published are never listed."""
    return [dataset_view(m) for m in storage.list_datasets() if caller.can_see(m, m["id"])]


def visible_dataset(storage: Storage, caller: Principal, dataset_id: str) -> dict[str, Any]:
    """The dataset's record; NotFoundError (404) when it is missing or not visible to the caller."""
    meta = storage.get_dataset(dataset_id)
    check_visible(caller, meta, f"dataset {dataset_id}", dataset_id)
    return meta


@router.get("/{dataset_id}", operation_id="get_dataset", response_model=Dataset, responses=_404)
def get_dataset(dataset_id: DatasetId, storage: StorageDep, caller: CallerDep) -> Dataset:
    return dataset_view(visible_dataset(storage, caller, dataset_id))


@router.delete("/{dataset_id}", operation_id="delete_dataset", status_code=204, responses=_404)
def delete_dataset(dataset_id: DatasetId, storage: StorageDep, caller: WriterDep) -> Response:
    """Delete the dataset and its share links (open sessions keep their loaded copy until they close)."""
    visible_dataset(storage, caller, dataset_id)
    storage.delete_dataset(dataset_id)
    return Response(status_code=204)


class _Sink:
    """A write-only file object whose written bytes are drained by a generator (zip streaming)."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.pos = 0

    def write(self, b: bytes) -> int:
        self.chunks.append(bytes(b))
        self.pos += len(b)
        return len(b)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def drain(self) -> bytes:
        out = b"".join(self.chunks)
        self.chunks.clear()
        return out


def zip_stream(root: Path) -> Iterator[bytes]:
    """The folder as a zip (stored, not compressed: the package files are compressed already),
    produced chunk by chunk without a temporary file."""
    sink = _Sink()
    with zipfile.ZipFile(sink, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:  # type: ignore[call-overload]
        for p in sorted(root.rglob("*")):
            if not p.is_file() or any(part.startswith(".") for part in p.relative_to(root).parts):
                continue
            with open(p, "rb") as src, zf.open(str(p.relative_to(root)), "w", force_zip64=True) as dst:
                for chunk in iter(lambda: src.read(1 << 20), b""):
                    dst.write(chunk)
                    yield sink.drain()
            yield sink.drain()
    yield sink.drain()


@router.get(
    "/{dataset_id}/package",
    operation_id="get_dataset_package",
    responses={
        200: {
            "content": {"application/zip": {}},
            "description": "the packaged warp dataset folder as a zip stream "
            "(manifest.json, package files, dataset.json, thumbnail)",
        },
        **_404,
    },
)
def get_dataset_package(
    dataset_id: DatasetId, storage: StorageDep, caller: CallerDep
) -> StreamingResponse:
    """Download the dataset as a zip (streamed; `ibr inspect` reads the unpacked folder)."""
    visible_dataset(storage, caller, dataset_id)  # 404 when there is no such dataset
    root = storage.dataset_dir(dataset_id)
    return StreamingResponse(
        zip_stream(root),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="{dataset_id}.zip"'},
    )


@router.get(
    "/{dataset_id}/thumbnail",
    operation_id="get_dataset_thumbnail",
    responses={
        200: {"content": {"image/jpeg": {}}, "description": "a small JPEG of the first photo"},
        **_404,
    },
)
def get_dataset_thumbnail(dataset_id: DatasetId, storage: StorageDep, caller: CallerDep) -> FileResponse:
    visible_dataset(storage, caller, dataset_id)  # 404 when there is no such dataset
    path = storage.dataset_dir(dataset_id) / THUMBNAIL_NAME
    if not path.is_file():
        raise HTTPException(404, detail=f"dataset {dataset_id} has no thumbnail")
    return FileResponse(path, media_type="image/jpeg")


@router.post(
    "/{dataset_id}/renders",
    operation_id="create_render",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=Job,
    responses={
        **_404,
        413: {"description": "over the per-request render budget (pixel-frames)"},
        422: {"description": "invalid camera path"},
        429: {"description": "the owner's queued and running renders use its render budget"},
    },
)
def create_render(
    dataset_id: DatasetId,
    body: RenderCreate,
    settings: SettingsDep,
    storage: StorageDep,
    tasks: TasksDep,
    caller: WriterDep,
) -> Job:
    """Render a camera path to MP4 as a job; when it succeeds, GET /v1/jobs/{id}/video."""
    visible_dataset(storage, caller, dataset_id)  # 404 when there is no such dataset
    options = body.model_dump(exclude_none=True)
    try:
        cost = check_render_request(options, dataset_frame_size(storage.dataset_dir(dataset_id)))
    except RenderPathError as e:
        raise HTTPException(422, detail=str(e)) from e
    try:
        check_render_budget(settings, storage, caller.id, cost)
    except RenderBudgetError as e:
        raise HTTPException(e.status, detail=e.detail) from e
    rec = new_job_record("render", options=options, dataset_id=dataset_id, owner=caller.id)
    rec["cost_pixel_frames"] = cost
    storage.create_job(rec)
    tasks.enqueue_job(rec["id"])
    return job_view(storage, rec)
