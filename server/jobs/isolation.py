"""Each job runs in a child process of its worker, so that it can be stopped and its memory returned.

A Python thread cannot be stopped from outside, and pycolmap or a large render can run for long
stretches between progress reports; a child process can be terminated at any moment (cancel: DELETE
/v1/jobs/{id}), and everything it allocated (numpy buffers, an EGL context, SfM state) goes back to the
system when it exits, however the allocator fragments. The worker thread that took the job keeps its
lease alive and watches for a cancel request while the child works.

Children come from multiprocessing's *forkserver*: a clean process started once (with the job modules
imported, so a child starts in milliseconds) that forks a child per job. Forking the worker itself is
not safe: its threads and native libraries (PyAV's scaler threads, OpenCV's pools, llvmpipe) hold
locks that a forked child inherits locked — measured here as job children hung in
`pthread_cond_destroy` inside libswscale during the fork's garbage collection. A child therefore gets
only picklable arguments and builds its own runner and queue connection.
"""

from __future__ import annotations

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

PRELOAD = ["server.jobs.tasks"]
"""Imported once by the fork server, so that job children do not pay for numpy, OpenCV, pycolmap."""

_context: multiprocessing.context.ForkServerContext | None = None


def _forkserver() -> multiprocessing.context.ForkServerContext:
    global _context
    if _context is None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        _context = ctx
    return _context


def run_in_child(
    target: Callable[..., None], args: tuple[Any, ...], should_stop: Callable[[], bool]
) -> int | None:
    """Run `target(*args)` (a module-level function, picklable arguments) in a child process; return
    its exit code, or None when `should_stop()` became true and the child was stopped (SIGTERM, then
    SIGKILL after GRACE_S)."""
    proc = _forkserver().Process(target=_child_main, args=(target, args, os.getpid()), name="ibr-job")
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


def _child_main(target: Callable[..., None], args: tuple[Any, ...], parent_pid: int) -> None:
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()
    target(*args)


def _exit_with_parent(parent_pid: int) -> None:
    """A child whose worker died (SIGKILL) stops too: its lease is gone and another worker resumes.
    (The child's parent is the fork server, so the worker is watched by its pid.)"""
    while True:
        time.sleep(1.0)
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            break
        except PermissionError:  # the pid was reused by another user's process: ours is gone
            break
    log.warning("job process: worker %d is gone; exiting", parent_pid)
    os._exit(3)
