"""/v1/datasets/{id}/shares: read-only share links on a dataset (created, listed, revoked by its owner)."""

from __future__ import annotations

from typing import Any
from urllib.parse import urlencode

from fastapi import APIRouter, Response, status

from proto.rest import Share, ShareCreated
from server.api.deps import DatasetId, ShareId, StorageDep, WriterDep
from server.api.routes.datasets import visible_dataset
from server.ids import now_ms
from server.owners import create_share
from server.storage import NotFoundError

router = APIRouter(prefix="/v1/datasets/{dataset_id}/shares", tags=["datasets"])

_404: dict[int | str, dict[str, Any]] = {404: {"description": "no such dataset (or share)"}}


@router.post(
    "",
    operation_id="create_share",
    status_code=status.HTTP_201_CREATED,
    response_model=ShareCreated,
    responses={**_404, 403: {"description": "a share link cannot create share links"}},
)
def create_dataset_share(dataset_id: DatasetId, storage: StorageDep, caller: WriterDep) -> ShareCreated:
    """A new read-only link: its secret opens this dataset's metadata, thumbnail, package and sessions."""
    visible_dataset(storage, caller, dataset_id)
    record, secret = create_share(storage, dataset_id, caller.id, created_ms=now_ms())
    viewer_url = f"/?{urlencode({'token': secret})}#/view/{dataset_id}"  # the web client's hash route
    return ShareCreated(**_public(record), secret=secret, viewer_url=viewer_url)


@router.get("", operation_id="list_shares", response_model=list[Share], responses=_404)
def list_dataset_shares(dataset_id: DatasetId, storage: StorageDep, caller: WriterDep) -> list[Share]:
    visible_dataset(storage, caller, dataset_id)
    return [Share(**_public(r)) for r in storage.list_shares(dataset_id)]


@router.delete("/{share_id}", operation_id="delete_share", status_code=204, responses=_404)
def delete_dataset_share(
    dataset_id: DatasetId, share_id: ShareId, storage: StorageDep, caller: WriterDep
) -> Response:
    """Revoke the link: its secret stops working at once (open sessions end when they close)."""
    visible_dataset(storage, caller, dataset_id)
    if not any(r["id"] == share_id for r in storage.list_shares(dataset_id)):
        raise NotFoundError(f"share {share_id} not found")
    storage.delete_share(share_id)
    return Response(status_code=204)


def _public(record: dict[str, Any]) -> dict[str, Any]:
    return {"id": record["id"], "dataset_id": record["dataset_id"], "created_ms": record.get("created_ms", 0)}
