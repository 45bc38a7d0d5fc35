"""`ibr worker`: a standalone queue consumer (Redis mode: run one per machine sharing the storage root).

Settings come from the IBR_* environment (server.core.config.Settings); the options override them.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)


def _watch_parent(parent_pid: int) -> None:
    """Exit when the parent (`ibr serve`) is gone, so an embedded worker never outlives it."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:
            log.warning("parent process %d is gone; stopping", parent_pid)
            os.kill(os.getpid(), signal.SIGTERM)
            return


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ibr worker", description=__doc__)
    parser.add_argument("--storage", type=Path, help="storage root (IBR_STORAGE)")
    parser.add_argument(
        "--queue-url",
        help="redis://host:port/db (IBR_QUEUE_URL); default: SQLite queue under the storage root",
    )
    parser.add_argument("--workers", type=int, default=1, help="consumer threads (default 1)")
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    from server.core.config import Settings
    from worker.queue import queue_description
    from worker.tasks import make_tasks

    overrides = {}
    if args.storage is not None:
        overrides["storage"] = args.storage
    if args.queue_url:
        overrides["queue_url"] = args.queue_url
    settings = Settings(**overrides)
    tasks = make_tasks(settings)
    reaper = tasks.reaper().start()
    if args.parent_pid:
        threading.Thread(target=_watch_parent, args=(args.parent_pid,), daemon=True).start()
    log.info(
        "ibr worker: %d thread(s), queue %s, storage %s",
        args.workers,
        queue_description(settings),
        Path(settings.storage).resolve(),
    )
    consumer = tasks.huey.create_consumer(
        workers=max(1, args.workers), worker_type="thread", periodic=False, initial_delay=0.05, max_delay=0.5
    )
    try:
        consumer.run()
    finally:
        reaper.stop()
    return 0
