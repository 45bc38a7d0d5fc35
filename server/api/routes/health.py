"""/healthz (liveness, no token) and /readyz (storage writable, queue reachable)."""

from __future__ import annotations

import os
import tempfile

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from proto.rest import Health, Ready
from server.api.deps import CallerDep, SettingsDep, StorageDep
from server.jobs.queue import queue_description

router = APIRouter(tags=["health"])


@router.get("/healthz", operation_id="healthz", response_model=Health)
def healthz() -> Health:
    """The process answers (no token needed)."""
    return Health(status="ok")


@router.get(
    "/readyz",
    operation_id="readyz",
    response_model=Ready,
    responses={503: {"model": Ready, "description": "a dependency is not ready"}},
)
def readyz(request: Request, settings: SettingsDep, storage: StorageDep, _: CallerDep) -> JSONResponse:
    """Storage root writable and the queue reachable."""
    checks: dict[str, str] = {}
    try:
        fd, p = tempfile.mkstemp(dir=storage.root, prefix=".ready-")
        os.close(fd)
        os.unlink(p)
        checks["storage"] = "ok"
    except OSError as e:
        checks["storage"] = f"not writable: {e}"
    try:
        request.app.state.tasks.huey.pending_count()
        checks["queue"] = "ok"
    except Exception as e:  # any backend error means "not ready", with its message
        checks["queue"] = f"unreachable: {type(e).__name__}: {e}"
    ok = all(v == "ok" for v in checks.values())
    body = Ready(
        status="ready" if ok else "not_ready",
        storage=str(storage.root),
        queue=queue_description(settings),
        checks=checks,
    )
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)
