"""The queue consumer that `ibr serve` runs beside the API on one machine (the default SQLite queue)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading

log = logging.getLogger(__name__)


class EmbeddedWorker:
    """The `ibr worker` child of `ibr serve`, restarted if it dies (a crash in a native library must
    not leave the queue without a consumer; the reaper then resumes the job it was running)."""

    def __init__(self, threads: int, env: dict[str, str], check_s: float = 2.0) -> None:
        self.cmd = [
            sys.executable,
            "-m",
            "cli",  # the `ibr worker` command, run by the same interpreter (no PATH lookup)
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
