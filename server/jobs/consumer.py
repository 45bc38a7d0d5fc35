"""A queue consumer: executes the tasks of the build queue and of the render queue (`ibr worker`)."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from pathlib import Path

from server.core.config import Settings
from server.jobs.queue import queue_description
from server.jobs.tasks import make_tasks

log = logging.getLogger(__name__)


def _watch_parent(parent_pid: int) -> None:
    """Exit when the parent (`ibr serve`) is gone, so an embedded worker never outlives it."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:
            log.warning("parent process %d is gone; stopping", parent_pid)
            os.kill(os.getpid(), signal.SIGTERM)
            return


def run_consumer(settings: Settings, threads: int = 1, parent_pid: int | None = None) -> None:
    """Consume the queue of `settings` with `threads` worker threads until stopped (SIGTERM/SIGINT),
    reaping stale jobs meanwhile; with `parent_pid`, stop when that process is gone."""
    tasks = make_tasks(settings)
    reaper = tasks.reaper().start()
    if parent_pid:
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    log.info(
        "ibr worker: %d thread(s), queue %s, storage %s",
        threads,
        queue_description(settings),
        Path(settings.storage).resolve(),
    )
    options = {"worker_type": "thread", "periodic": False, "initial_delay": 0.05, "max_delay": 0.5}
    renders = None
    if tasks.render_huey is not None and tasks.render_huey is not tasks.huey:
        renders = tasks.render_huey.create_consumer(workers=max(1, settings.render_workers), **options)
        renders.start()  # its own threads; the build consumer below owns the signal handlers
    consumer = tasks.huey.create_consumer(workers=max(1, threads), **options)
    try:
        consumer.run()
    finally:
        if renders is not None:
            renders.stop()
        reaper.stop()
