"""/v1/jobs: start a build from a photoset, follow its progress (JSON or server-sent events)."""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator

from fastapi import APIRouter, HTTPException, Request, Response, status
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse

from proto.rest import Job, JobCreate
from server.api.deps import CallerDep, JobId, StorageDep, TasksDep, WriterDep
from server.api.routes.photosets import visible_photoset
from server.jobs.records import JobRecord, is_terminal, new_job_record, request_cancel
from server.jobs.runner import build_config, log_tail
from server.owners import Principal, check_visible
from server.storage import NotFoundError, Storage

log = logging.getLogger(__name__)

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

EVENT_POLL_S = 0.25
EVENT_KEEPALIVE_S = 15.0


def job_view(storage: Storage, rec: JobRecord) -> Job:
    """The public form of a job record (log tail read live from the build log)."""
    fields = {k: rec.get(k) for k in Job.model_fields if k != "log_tail"}
    fields["timings"] = {
        k: float(v) for k, v in (rec.get("timings") or {}).items() if isinstance(v, (int, float))
    }
    fields["attempts"] = int(rec.get("attempts") or 0)
    fields["log_tail"] = log_tail(storage, rec)
    if rec.get("kind") == "render" and rec.get("state") == "succeeded":
        # the URL is the API's business: the job runner records what it rendered, not where to get it
        fields["result"] = {**(rec.get("result") or {}), "video": f"/v1/jobs/{rec['id']}/video"}
    return Job.model_validate(fields)


@router.post(
    "",
    operation_id="create_job",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=Job,
    responses={404: {"description": "no such photoset"}, 422: {"description": "invalid options"}},
)
def create_job(body: JobCreate, storage: StorageDep, tasks: TasksDep, caller: WriterDep) -> Job:
    """Queue a build of the photoset; follow it with GET /v1/jobs/{id} or /events."""
    visible_photoset(storage, caller, body.photoset_id)  # 404 when there is no such photoset
    try:
        build_config(body.options)  # refuse bad --set assignments now, not in the worker
    except (ValueError, TypeError) as e:
        raise HTTPException(422, detail=f"options.set: {e}") from e
    rec = new_job_record(
        "build", options=body.options.model_dump(), photoset_id=body.photoset_id, owner=caller.id
    )
    storage.create_job(rec)
    tasks.enqueue_job(rec["id"])
    log.info("job %s queued (photoset %s)", rec["id"], body.photoset_id)
    return job_view(storage, rec)


@router.get("", operation_id="list_jobs", response_model=list[Job])
def list_jobs(storage: StorageDep, caller: CallerDep) -> list[Job]:
    """The caller's jobs (every one for an admin), oldest first."""
    mine = [r for r in storage.list_jobs() if caller.can_see(r)]
    return [job_view(storage, r) for r in sorted(mine, key=lambda r: r.get("created_ms", 0))]


def visible_job(storage: Storage, caller: Principal, job_id: str) -> JobRecord:
    """The job's record; NotFoundError (404) when it is missing or not the caller's."""
    rec = storage.get_job(job_id)
    check_visible(caller, rec, f"job {job_id}")
    return rec


@router.get(
    "/{job_id}", operation_id="get_job", response_model=Job, responses={404: {"description": "no such job"}}
)
def get_job(job_id: JobId, storage: StorageDep, caller: CallerDep) -> Job:
    """State (queued|running|succeeded|failed), stage, progress 0–1, timings, log tail, error."""
    return job_view(storage, visible_job(storage, caller, job_id))


@router.delete(
    "/{job_id}",
    operation_id="delete_job",
    status_code=204,
    response_model=None,
    responses={
        202: {"model": Job, "description": "the job was queued or running: it is cancelled"},
        204: {"description": "the finished job, its log and its files were removed"},
        404: {"description": "no such job"},
    },
)
def delete_job(job_id: JobId, storage: StorageDep, caller: WriterDep) -> Response:
    """Cancel a queued or running job (202: a queued one ends at once, a running one is stopped by its
    worker within seconds and its partial files removed), or delete a finished one (204: record, log,
    working folder, video; a dataset it published stays)."""
    if is_terminal(visible_job(storage, caller, job_id)):
        storage.delete_job(job_id)
        log.info("job %s deleted", job_id)
        return Response(status_code=204)
    rec = storage.update_job(job_id, request_cancel)  # queued: cancelled now; running: flagged
    if rec["state"] == "cancelled":
        storage.remove_job_outputs(job_id)  # it was queued: nothing runs it any more
    log.info("job %s: cancel requested (%s)", job_id, rec["state"])
    return JSONResponse(job_view(storage, rec).model_dump(mode="json"), status_code=202)


@router.get(
    "/{job_id}/events",
    operation_id="job_events",
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "`event: progress` with a Job as data on every change; "
            "`event: end` with the final Job, then the stream closes",
        },
        404: {"description": "no such job"},
    },
)
async def job_events(
    job_id: JobId, request: Request, storage: StorageDep, caller: CallerDep
) -> StreamingResponse:
    """Server-sent events of the job's progress until it succeeds or fails."""
    visible_job(storage, caller, job_id)  # 404 before the stream starts when there is no such job

    async def stream() -> AsyncIterator[str]:
        last = None
        idle = 0.0
        while True:
            if await request.is_disconnected():
                return
            try:
                rec = await asyncio.to_thread(storage.get_job, job_id)
            except NotFoundError:
                yield 'event: error\ndata: {"detail": "job deleted"}\n\n'
                return
            except ValueError:
                await asyncio.sleep(EVENT_POLL_S)  # a record being replaced: read it again
                continue
            view = job_view(storage, rec)
            key = (view.state, view.stage, view.progress, view.attempts, view.error)
            if is_terminal(rec):
                yield f"event: end\ndata: {view.model_dump_json()}\n\n"
                return
            if key != last:
                last = key
                idle = 0.0
                yield f"event: progress\ndata: {view.model_dump_json()}\n\n"
            elif idle >= EVENT_KEEPALIVE_S:
                idle = 0.0
                yield ": keep-alive\n\n"
            await asyncio.sleep(EVENT_POLL_S)
            idle += EVENT_POLL_S

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.get(
    "/{job_id}/video",
    operation_id="get_job_video",
    responses={
        200: {"content": {"video/mp4": {}}, "description": "the rendered MP4"},
        404: {"description": "no such job or no video (yet)"},
        409: {"description": "the job has not succeeded"},
    },
)
def get_job_video(job_id: JobId, storage: StorageDep, caller: CallerDep) -> FileResponse:
    """The MP4 of a succeeded render job (POST /v1/datasets/{id}/renders)."""
    rec = visible_job(storage, caller, job_id)
    if rec.get("kind") != "render":
        raise HTTPException(404, detail=f"job {job_id} is a {rec.get('kind')} job: it has no video")
    if rec["state"] != "succeeded":
        raise HTTPException(409, detail=json.dumps({"state": rec["state"], "error": rec.get("error")}))
    path = storage.render_path(job_id)
    if not path.is_file():
        raise HTTPException(404, detail=f"video of job {job_id} is missing from storage")
    return FileResponse(path, media_type="video/mp4", filename=f"render-{job_id}.mp4")
