"""The FastAPI application factory: REST routes, the render-session websocket, the static web client."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, status
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from server.api.routes import datasets, health, jobs, photosets, sessions, shares
from server.core.config import Settings
from server.jobs.tasks import Tasks, make_tasks
from server.read_deadlines import BodyDeadlineMiddleware
from server.storage import NotFoundError, Storage

log = logging.getLogger(__name__)

API_VERSION = "1.0.0"


async def not_found(request: Request, exc: Exception) -> JSONResponse:
    """A `NotFoundError` escaping a route (no photoset/job/dataset with that id): 404 with its message,
    the body `HTTPException(404, detail=...)` would give."""
    return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_404_NOT_FOUND)


def create_app(settings: Settings | None = None, tasks: Tasks | None = None) -> FastAPI:
    """The app for `settings` (default: from the IBR_* environment).

    `tasks` is the `server.jobs.tasks.Tasks` used to enqueue jobs (default: made from the settings; the
    consumer that executes them is started separately: `ibr serve` or `ibr worker`).
    """
    settings = settings or Settings()
    storage = Storage(settings.storage)
    if tasks is None:
        tasks = make_tasks(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        try:
            yield
        finally:
            service = getattr(app.state, "render_service", None)
            if service is not None:
                service.close()

    app = FastAPI(
        title="ibr walkthrough service",
        version=API_VERSION,
        lifespan=lifespan,
        description="Upload photos, build packaged warp datasets, stream free-viewpoint "
        "walkthroughs. See docs/api.md and docs/protocol.md.",
    )
    app.state.settings = settings
    app.state.storage = storage
    app.state.tasks = tasks
    app.state.render_service = None  # created by the first render session (server.api.routes.sessions)
    app.state.session_counts = {}
    # inside CORS (added after it is outermost), so that a browser can read the 408
    app.add_middleware(
        BodyDeadlineMiddleware,
        timeout_s=settings.body_timeout_s,
        min_rate_bytes_s=settings.body_min_rate_bytes_s,
        idle_timeout_s=settings.body_idle_timeout_s,
    )
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"], allow_headers=["*"]
        )
    app.add_exception_handler(NotFoundError, not_found)
    for module in (health, photosets, jobs, datasets, shares, sessions):
        app.include_router(module.router)
    web = settings.web_dir
    if web.is_dir() and any(web.iterdir()):
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    return app
