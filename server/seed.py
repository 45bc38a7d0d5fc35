"""Seeding a storage root with a scene folder at start-up (`ibr serve --seed-scene DIR`, the demo)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from proto.rest import BuildOptions
from server.jobs.records import new_job_record
from server.jobs.tasks import Tasks
from server.storage import Storage
from server.uploads import PhotosetWriter


def seed_scene(
    storage: Storage,
    tasks: Tasks,
    scene_dir: Path,
    owner: str,
    options: dict[str, Any] | None = None,
) -> str | None:
    """Upload `scene_dir` (images/ + cameras.json) as a photoset owned by `owner` and queue its build,
    unless a live or succeeded job from the same folder for the same owner exists. Returns the job id
    queued or found."""
    scene_dir = scene_dir.resolve()
    tag = f"seed:{scene_dir}"
    for rec in storage.list_jobs():
        if rec.get("seed") == tag and rec.get("owner") == owner and rec["state"] != "failed":
            if rec["state"] != "succeeded" or storage.dataset_exists(rec["id"]):
                return rec["id"]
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
        meta = writer.publish(scene_dir.name, owner=owner)
    except BaseException:
        writer.discard()
        raise
    opts = BuildOptions.model_validate({"name": scene_dir.name, **(options or {})})
    rec = new_job_record(
        "build", options=opts.model_dump(), photoset_id=meta["id"], seed=tag, owner=owner
    )
    storage.create_job(rec)
    tasks.enqueue_job(rec["id"])
    return rec["id"]
