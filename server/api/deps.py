"""FastAPI dependencies as `Annotated` aliases: settings, storage, queue, the caller (a `Principal`)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from proto.rest import ID_PATTERN
from server.core.config import Settings
from server.owners import Principal, principal_for
from server.storage import Storage

_bearer = HTTPBearer(
    auto_error=False, description="an API token from IBR_TOKENS (or the dev token `ibr serve` prints)"
)


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_storage(request: Request) -> Storage:
    return request.app.state.storage  # type: ignore[no-any-return]


def get_tasks(request: Request) -> Any:
    """The `server.jobs.tasks.Tasks` of this process (enqueues jobs)."""
    return request.app.state.tasks


def require_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> Principal:
    """The caller from ``Authorization: Bearer <token or share secret>``; 401 when missing or unknown."""
    principal = principal_for(
        request.app.state.settings,
        request.app.state.storage,
        credentials.credentials if credentials else None,
    )
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="missing or unknown API token: send 'Authorization: Bearer <token>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return principal


def require_writer(principal: Annotated[Principal, Depends(require_token)]) -> Principal:
    """The caller, when it may create or delete things: a share link is read-only (403)."""
    if principal.read_only:
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="a share link is read-only")
    return principal


SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]
TasksDep = Annotated[Any, Depends(get_tasks)]
CallerDep = Annotated[Principal, Depends(require_token)]
"""Any authenticated caller, share links included (read routes)."""
WriterDep = Annotated[Principal, Depends(require_writer)]
"""An API token's caller (routes that create, change or delete)."""

PhotosetId = Annotated[str, Path(pattern=ID_PATTERN, description="photoset id (16 hex digits)")]
JobId = Annotated[str, Path(pattern=ID_PATTERN, description="job id (16 hex digits)")]
DatasetId = Annotated[str, Path(pattern=ID_PATTERN, description="dataset id (16 hex digits)")]
ShareId = Annotated[str, Path(pattern=ID_PATTERN, description="share link id (16 hex digits)")]
