"""Each job runs in a child process of its worker, so that it can be stopped and its memory returned.

A Python thread cannot be stopped from outside, and pycolmap or a large render can run for long
stretches between progress reports; a child process can be terminated at any moment (cancel: DELETE
/v1/jobs/{id}), and everything it allocated (numpy buffers, an EGL context, SfM state) goes back to the
system when it exits, however the allocator fragments. The worker thread that took the job keeps its
lease alive and watches for a cancel request while the child works.

The child is forked (no re-import: it starts in milliseconds and sees the parent's configuration); it
must not share the queue's SQLite connection with its parent, hence `reset_queue_after_fork`.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

POLL_S = 0.25
"""How often the worker thread looks at the child and for a cancel request."""
GRACE_S = 2.0
"""After SIGTERM, how long a child may take to exit before SIGKILL."""

_inherited: list[Any] = []
"""Connections inherited from the parent: kept referenced (never closed in the child) so that their
finalisers cannot touch the parent's database handle."""


def run_in_child(target: Callable[[], None], should_stop: Callable[[], bool]) -> int | None:
    """Run `target` in a forked child; return its exit code, or None when `should_stop()` became true
    and the child was stopped (SIGTERM, then SIGKILL after GRACE_S)."""
    ctx = multiprocessing.get_context("fork")
    proc = ctx.Process(target=_child_main, args=(target, os.getpid()), name="ibr-job")
    proc.start()
    try:
        while True:
            proc.join(POLL_S)
            if proc.exitcode is not None:
                return proc.exitcode
            if should_stop():
                stop_child(proc)
                return None
    except BaseException:
        stop_child(proc)
        raise


def stop_child(proc: multiprocessing.process.BaseProcess) -> None:
    """SIGTERM the child, SIGKILL it if it is still there after GRACE_S, and reap it."""
    if proc.exitcode is None:
        proc.terminate()
        proc.join(GRACE_S)
    if proc.exitcode is None:
        proc.kill()
        proc.join(5.0)


def _child_main(target: Callable[[], None], parent_pid: int) -> None:
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()
    target()


def _exit_with_parent(parent_pid: int) -> None:
    """A child whose worker died (SIGKILL) stops too: its lease is gone and another worker resumes."""
    while os.getppid() == parent_pid:
        time.sleep(1.0)
    log.warning("job process: worker %d is gone; exiting", parent_pid)
    os._exit(3)


def reset_queue_after_fork(huey: Any) -> None:
    """In a forked child: give huey's SQL storage a fresh lock and connection (the parent's lock may
    have been held by another thread at fork time, and an SQLite connection must not cross a fork).
    Redis storage needs nothing: redis-py's pool reconnects in a new process by itself."""
    storage = getattr(huey, "storage", None)
    if storage is None or not hasattr(storage, "_conn"):
        return
    with contextlib.suppress(AttributeError):
        _inherited.append(storage._conn)
        storage._conn = None
        storage.lock = threading.Lock()
