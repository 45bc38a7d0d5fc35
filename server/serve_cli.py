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
import re
import secrets
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def seed_scene(
    storage: Any, tasks: Any, scene_dir: Path, options: dict[str, Any] | None = None
) -> str | None:
    """Upload `scene_dir` (images/ + cameras.json) as a photoset and queue its build, unless a live or
    succeeded job from the same folder exists. Returns the job id queued or found."""
    from proto.rest import BuildOptions
    from server.uploads import PhotosetWriter
    from worker.jobs import new_job_record

    scene_dir = scene_dir.resolve()
    tag = f"seed:{scene_dir}"
    for rec in storage.list_jobs():
        if rec.get("seed") == tag and rec.get("state") != "failed":
            if rec.get("state") != "succeeded" or storage.dataset_exists(rec["id"]):
                return str(rec["id"])
    images = scene_dir / "images" if (scene_dir / "images").is_dir() else scene_dir
    writer = PhotosetWriter(storage, limit=1 << 40, max_files=10_000, max_zip_entries=0)
    try:
        for p in sorted(images.iterdir()):
            if p.is_file() and p.suffix.lower() in (".jpg", ".jpeg", ".png"):
                with open(p, "rb") as f:
                    writer.add_file(p.name, f)
        cams = scene_dir / "cameras.json"
        if cams.is_file():
            with open(cams, "rb") as f:
                writer.add_file("cameras.json", f)
        meta = writer.publish(scene_dir.name)
    except BaseException:
        writer.discard()
        raise
    opts = BuildOptions.model_validate({"name": scene_dir.name, **(options or {})})
    rec = new_job_record("build", photoset_id=meta["id"], options=opts.model_dump(), seed=tag)
    storage.create_job(rec)
    tasks.enqueue_job(rec["id"])
    return str(rec["id"])


class EmbeddedWorker:
    """The `ibr worker` child of `ibr serve`, restarted if it dies (a crash in a native library must
    not leave the queue without a consumer; the reaper then resumes the job it was running)."""

    def __init__(self, threads: int, env: dict[str, str], check_s: float = 2.0) -> None:
        self.cmd = [
            sys.executable,
            "-m",
            "proto.cli",
            "worker",
            "--workers",
            str(threads),
            "--parent-pid",
            str(os.getpid()),
        ]
        self.env = env
        self._stopping = threading.Event()
        self.proc = subprocess.Popen(self.cmd, env=env)
        self._watch = threading.Thread(
            target=self._supervise, args=(check_s,), daemon=True, name="ibr-worker-supervisor"
        )
        self._watch.start()

    def _supervise(self, check_s: float) -> None:
        while not self._stopping.wait(check_s):
            code = self.proc.poll()
            if code is not None and not self._stopping.is_set():
                log.warning("embedded worker exited with %s; restarting it", code)
                self.proc = subprocess.Popen(self.cmd, env=self.env)

    def stop(self) -> None:
        self._stopping.set()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)


class RedactTokens(logging.Filter):
    """Masks ``token=…`` in log lines (uvicorn logs websocket URLs with their query string)."""

    _pattern = re.compile(r"(token=|ibr-token\.)[^&\s\"']+")

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "token" in message:
            record.msg, record.args = self._pattern.sub(r"\1***", message), None
        return True


def _exit_on_signal(signum: int, frame: object) -> None:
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

    import uvicorn

    from server.app import create_app
    from server.core.config import Settings, TokenSpec
    from server.storage import Storage
    from worker.tasks import make_tasks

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
        settings = settings.model_copy(update={"tokens": [TokenSpec(token=dev_token, name="dev")]})
    tasks = make_tasks(settings)
    storage = Storage(settings.storage)

    env = dict(os.environ, IBR_STORAGE=str(storage.root), IBR_RENDER_BACKEND=settings.render_backend)
    if settings.queue_url:
        env["IBR_QUEUE_URL"] = settings.queue_url
    worker = EmbeddedWorker(settings.embedded_workers, env) if settings.embedded_workers > 0 else None
    reaper = tasks.reaper().start()
    try:
        if args.seed_scene is not None:
            jid = seed_scene(storage, tasks, args.seed_scene)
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
            ws="websockets-sansio",
            log_config=log_config,
        )
    finally:
        reaper.stop()
        if worker is not None:
            worker.stop()
    return 0
