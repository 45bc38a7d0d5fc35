"""Huey tasks: build/render jobs and the per-image parts they fan out.

Tasks are registered on a huey instance made from the settings (`server.jobs.queue.make_huey`), so the
API process (which enqueues) and every consumer (which executes) agree on names:
``ibr.job`` (one whole job, see server.jobs.runner.JobRunner.run_job) and ``ibr.part`` (one image of a
per-image stage). Job state lives in the job records, not in huey results.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from huey import Huey

from server.core.config import Settings
from server.jobs.queue import make_huey
from server.jobs.runner import JobRunner, Reaper
from server.storage import Storage

log = logging.getLogger(__name__)

RETRY_DELAY_S = 5


@dataclass
class Tasks:
    """The huey instance, its registered tasks and the runner they call."""

    huey: Huey
    runner: JobRunner
    settings: Settings
    job_task: Any = None
    part_task: Any = None

    def enqueue_job(self, job_id: str) -> None:
        self.job_task(job_id)

    def enqueue_part(self, job_id: str, stage: str, i: int) -> None:
        self.part_task(job_id, stage, i)

    def reaper(self) -> Reaper:
        """A (not yet started) reaper thread for this process."""
        return Reaper(self.runner, self.settings.reaper_interval_s)


def make_tasks(settings: Settings, huey: Huey | None = None) -> Tasks:
    """Register the tasks on `huey` (default: `make_huey(settings)`) and return them."""
    huey = huey or make_huey(settings)
    storage = Storage(settings.storage)
    holder: dict[str, Tasks] = {}
    runner = JobRunner(
        settings,
        storage,
        enqueue_job=lambda jid: holder["t"].enqueue_job(jid),
        enqueue_part=lambda jid, stage, i: holder["t"].enqueue_part(jid, stage, i),
    )

    @huey.task(name="ibr.job", retries=max(0, settings.job_max_attempts - 1), retry_delay=RETRY_DELAY_S)
    def run_job(job_id: str) -> None:
        """Run one build or render job to its end (or until its lease is taken over)."""
        runner.run_job(job_id)

    @huey.task(name="ibr.part")
    def run_part(job_id: str, stage: str, i: int) -> None:
        """Compute one image of a per-image stage for a running job (skipped when already done)."""
        runner.run_part(job_id, stage, i)

    tasks = Tasks(huey=huey, runner=runner, settings=settings, job_task=run_job, part_task=run_part)
    holder["t"] = tasks
    return tasks
