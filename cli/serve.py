"""`ibr serve`: the REST API, render sessions and an embedded queue consumer, in one command.

    ibr serve [--host 127.0.0.1] [--port 8000] [--storage DIR] [--seed-scene DIR] [--workers N]

Without IBR_TOKENS a development token is generated and printed with the URL (and the browser URL
with ?token=…). With the default SQLite queue the consumer runs as a child process (`ibr worker`,
stopped with the server); with IBR_QUEUE_URL=redis://… pass --workers 0 and run `ibr worker`
wherever the storage root is mounted. `--seed-scene DIR` (a folder with images/ and optionally
cameras.json, e.g. from `ibr synth`) uploads it at start-up and queues its build, once.
"""

from __future__ import annotations

import argparse
import logging
import os
import secrets
import signal
from pathlib import Path
from typing import Any

import uvicorn

from server.app import create_app
from server.core.config import Settings, TokenSpec
from server.jobs.embedded_worker import EmbeddedWorker
from server.jobs.tasks import make_tasks
from server.log_redaction import RedactTokens
from server.read_deadlines import header_deadline_protocol
from server.seed import seed_scene
from server.storage import Storage

log = logging.getLogger(__name__)


def _exit_on_signal(_signum: int, _frame: object) -> None:
    raise SystemExit(0)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="ibr serve", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--storage", type=Path, help="storage root (IBR_STORAGE; default data/ibr-storage)")
    parser.add_argument("--seed-scene", type=Path, help="upload and build this scene folder at start-up")
    parser.add_argument(
        "--workers",
        type=int,
        help="embedded consumer threads (IBR_EMBEDDED_WORKERS; 0: none, e.g. with Redis workers)",
    )
    parser.add_argument("--backend", choices=("gl", "reference"), help="render backend (IBR_RENDER_BACKEND)")
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )

    overrides: dict[str, Any] = {}
    if args.storage is not None:
        overrides["storage"] = args.storage.resolve()
    if args.workers is not None:
        overrides["embedded_workers"] = args.workers
    if args.backend:
        overrides["render_backend"] = args.backend
    settings = Settings(**overrides)
    dev_token = None
    if not settings.tokens:
        dev_token = secrets.token_urlsafe(18)
        settings = settings.model_copy(
            update={"tokens": [TokenSpec(token=dev_token, name="dev", owner="dev")]}
        )
    tasks = make_tasks(settings)
    storage = Storage(settings.storage)

    env = dict(os.environ, IBR_STORAGE=str(storage.root), IBR_RENDER_BACKEND=settings.render_backend)
    if settings.queue_url:
        env["IBR_QUEUE_URL"] = settings.queue_url
    worker = EmbeddedWorker(settings.embedded_workers, env) if settings.embedded_workers > 0 else None
    reaper = tasks.reaper().start()
    try:
        if args.seed_scene is not None:
            # the seeded scene belongs to the first token's owner (the dev token in the demo)
            jid = seed_scene(storage, tasks, args.seed_scene, settings.owner_of(settings.tokens[0]))
            print(f"seed scene {args.seed_scene}: build job {jid} (GET /v1/jobs/{jid})", flush=True)
        url = f"http://{args.host}:{args.port}"
        print(f"ibr serve: {url}  (storage {storage.root})", flush=True)
        if dev_token:
            print(f"dev token: {dev_token}", flush=True)
            print(f"open: {url}/?token={dev_token}", flush=True)
        app = create_app(settings, tasks)
        # uvicorn shuts down gracefully on SIGINT/SIGTERM, restores these handlers and re-raises the
        # signal: exiting through SystemExit lets the `finally` below stop the embedded worker.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _exit_on_signal)
        redact = RedactTokens()
        log_config = dict(uvicorn.config.LOGGING_CONFIG)
        log_config["filters"] = {"redact": {"()": lambda: redact}}
        log_config["handlers"] = {k: {**v, "filters": ["redact"]} for k, v in log_config["handlers"].items()}
        uvicorn.run(
            app,
            host=args.host,
            port=args.port,
            log_level=args.log_level,
            # uvicorn has no deadline on request headers: this protocol class adds one (and closes
            # connections whose unread body goes on arriving after the response)
            http=header_deadline_protocol(settings.header_timeout_s, settings.body_timeout_s),
            ws="websockets-sansio",
            log_config=log_config,
        )
    finally:
        reaper.stop()
        if worker is not None:
            worker.stop()
    return 0
