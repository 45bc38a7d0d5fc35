"""Who may see what: the caller's `Principal`, owner stamps on stored records, and share links.

Every photoset, job and dataset records the ``owner`` (a principal id) that created it; a dataset
inherits its build job's owner. A caller sees only its own records; an admin sees every record; anyone
else gets the same 404 as for an id that does not exist (no existence leak). Records written before
owners existed carry none and are visible to admins only.

A share link is an explicit, revocable, read-only grant on one dataset: the owner creates it
(`POST /v1/datasets/{id}/shares`) and hands out its secret, which works wherever a token does, but only
to read that dataset (metadata, thumbnail, package, render sessions). The secret is stored hashed
(``ROOT/shares/<share id>.json``), so a leaked storage root leaks no working link.
"""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from server.core.config import Settings, TokenSpec
from server.ids import is_id
from server.storage import NotFoundError, Storage

SHARE_PREFIX = "share-"
"""Share secrets start with this, so that logs and clients can tell them from API tokens."""


@dataclass(frozen=True)
class Principal:
    """The authenticated caller of a request or session."""

    id: str
    """Stamped as ``owner`` on what this caller creates."""
    admin: bool = False
    spec: TokenSpec | None = None
    """The API token's spec (limits); None for a share link."""
    shared_dataset: str | None = None
    """Set for a share link: the one dataset it may read; it may write nothing."""

    @property
    def read_only(self) -> bool:
        return self.shared_dataset is not None

    def can_see(self, record: Mapping[str, Any], dataset_id: str | None = None) -> bool:
        """Whether this caller may read `record` (a dataset's record when `dataset_id` is its id)."""
        if self.shared_dataset is not None:
            return dataset_id is not None and dataset_id == self.shared_dataset
        return self.admin or (record.get("owner") is not None and record.get("owner") == self.id)


def principal_for(settings: Settings, storage: Storage, value: str | None) -> Principal | None:
    """The principal of a presented token or share secret; None when it is neither."""
    spec = settings.token(value)
    if spec is not None:
        return Principal(id=settings.owner_of(spec), admin=spec.admin, spec=spec)
    if value and value.startswith(SHARE_PREFIX):
        share = find_share(storage, value)
        if share is not None and storage.dataset_exists(share["dataset_id"]):
            return Principal(id=f"share:{share['id']}", shared_dataset=share["dataset_id"])
    return None


def check_visible(
    principal: Principal, record: Mapping[str, Any], what: str, dataset_id: str | None = None
) -> None:
    """NotFoundError (the API's 404, worded as for a missing id) unless `principal` may see `record`."""
    if not principal.can_see(record, dataset_id):
        raise NotFoundError(f"{what} not found")


# ------------------------------------------------------------------------------------ share links
def _digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def create_share(
    storage: Storage, dataset_id: str, owner: str, created_ms: float
) -> tuple[dict[str, Any], str]:
    """A new share link on `dataset_id`: (its stored record, its secret — shown once, never stored)."""
    share_id = secrets.token_hex(8)
    secret = f"{SHARE_PREFIX}{share_id}-{secrets.token_urlsafe(24)}"
    record = {
        "id": share_id,
        "dataset_id": dataset_id,
        "owner": owner,
        "created_ms": created_ms,
        "sha256": _digest(secret),
    }
    storage.write_share(record)
    return record, secret


def find_share(storage: Storage, secret: str) -> dict[str, Any] | None:
    """The share record a secret belongs to (its id is embedded; the digest must match)."""
    share_id = secret[len(SHARE_PREFIX) :].split("-", 1)[0]
    if not is_id(share_id):
        return None
    try:
        record = storage.get_share(share_id)
    except (NotFoundError, ValueError):
        return None
    if not secrets.compare_digest(str(record.get("sha256", "")), _digest(secret)):
        return None
    return record
