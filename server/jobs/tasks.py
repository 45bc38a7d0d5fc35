"""Huey tasks: build/render jobs and the per-image parts they fan out.

Tasks are registered on huey instances made from the settings (`server.jobs.queue.make_huey`), so the
API process (which enqueues) and every consumer (which executes) agree on names:
``ibr.job`` (one whole build job, see server.jobs.runner.JobRunner.run_job) and ``ibr.part`` (one image
of a per-image stage) on the build queue; ``ibr.render`` (one render job) on the render queue, which has
consumer threads of its own so that a long render never holds up a build. Job state lives in the job
records, not in huey results.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from huey import Huey

from server.core.config import Settings
from server.jobs.queue import RENDER_SUFFIX, make_huey
from server.jobs.runner import JobRunner, Reaper
from server.storage import NotFoundError, Storage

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
    render_huey: Huey | None = None
    """The render queue (the build queue itself when a huey was given to make_tasks)."""
    render_task: Any = None

    def enqueue_job(self, job_id: str) -> None:
        """Queue the job on its kind's queue (a job without a record goes to the build queue, where
        its task finds nothing to do)."""
        try:
            kind = self.runner.storage.get_job(job_id).get("kind")
        except (NotFoundError, ValueError):
            kind = "build"
        if kind == "render":
            self.render_task(job_id)
        else:
            self.job_task(job_id)

    def enqueue_part(self, job_id: str, stage: str, i: int) -> None:
        self.part_task(job_id, stage, i)

    def reaper(self) -> Reaper:
        """A (not yet started) reaper thread for this process."""
        return Reaper(self.runner, self.settings.reaper_interval_s)


def make_tasks(settings: Settings, huey: Huey | None = None) -> Tasks:
    """Register the tasks on `huey` (default: `make_huey(settings)`, and a render queue beside it; a
    given huey carries both) and return them."""
    render_huey = huey or make_huey(settings, RENDER_SUFFIX)
    huey = huey or make_huey(settings)
    storage = Storage(settings.storage)
    holder: dict[str, Tasks] = {}

    runner = JobRunner(
        settings,
        storage,
        enqueue_job=lambda jid: holder["t"].enqueue_job(jid),
        enqueue_part=lambda jid, stage, i: holder["t"].enqueue_part(jid, stage, i),
        child_entry=run_job_in_child,
    )

    @huey.task(name="ibr.job", retries=max(0, settings.job_max_attempts - 1), retry_delay=RETRY_DELAY_S)
    def run_job(job_id: str) -> None:
        """Run one build or render job to its end (or until its lease is taken over)."""
        runner.run_job(job_id)

    @huey.task(name="ibr.part")
    def run_part(job_id: str, stage: str, i: int) -> None:
        """Compute one image of a per-image stage for a running job (skipped when already done)."""
        runner.run_part(job_id, stage, i)

    @render_huey.task(
        name="ibr.render", retries=max(0, settings.job_max_attempts - 1), retry_delay=RETRY_DELAY_S
    )
    def run_render(job_id: str) -> None:
        """Run one render job to its end (the same runner entry point as a build)."""
        runner.run_job(job_id)

    tasks = Tasks(
        huey=huey,
        runner=runner,
        settings=settings,
        job_task=run_job,
        part_task=run_part,
        render_huey=render_huey,
        render_task=run_render,
    )
    holder["t"] = tasks
    return tasks


def run_job_in_child(settings_json: str, job_id: str, lease_owner: str) -> None:
    """A job's child process (server.jobs.isolation): its own queue connection and runner, then the job
    under the lease its parent worker holds and renews."""
    tasks = make_tasks(Settings.model_validate_json(settings_json))
    tasks.runner.execute_leased(job_id, lease_owner)
