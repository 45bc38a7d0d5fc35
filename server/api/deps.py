"""FastAPI dependencies as `Annotated` aliases: settings, storage, queue, the caller's token."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from proto.rest import ID_PATTERN
from server.core.config import Settings, TokenSpec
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
) -> TokenSpec:
    """The caller's TokenSpec from ``Authorization: Bearer <token>``; 401 when missing or unknown."""
    settings: Settings = request.app.state.settings
    spec = settings.token(credentials.credentials if credentials else None)
    if spec is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="missing or unknown API token: send 'Authorization: Bearer <token>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return spec


SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]
TasksDep = Annotated[Any, Depends(get_tasks)]
TokenDep = Annotated[TokenSpec, Depends(require_token)]

PhotosetId = Annotated[str, Path(pattern=ID_PATTERN, description="photoset id (16 hex digits)")]
JobId = Annotated[str, Path(pattern=ID_PATTERN, description="job id (16 hex digits)")]
DatasetId = Annotated[str, Path(pattern=ID_PATTERN, description="dataset id (16 hex digits)")]
