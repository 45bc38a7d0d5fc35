"""Build jobs through the runner: per-image stages fan out as part tasks claimed through lease files,
progress and timings reach the record, the dataset is published with its thumbnail, a retry resumes.

The build itself is injected, as the render step is in test_runner.py: `SmallBuild` has the contract of
`worker.build.run_build` / `make_pipeline` (a real `worker.pipeline.Pipeline`, three cheap stages over
the uploaded photos), so these tests run in a fraction of a second and are about the runner's part.
The real build is exercised by tests/worker/test_build.py and, through `ibr serve`, tests/server/test_e2e.py.
"""

from __future__ import annotations

import io
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from huey import MemoryHuey

from server.core.config import Settings
from server.ids import now_ms
from server.jobs import runner as runner_module
from server.jobs.records import new_job_record
from server.jobs.runner import RetryJob
from server.jobs.tasks import Tasks, make_tasks
from server.storage import Storage
from server.uploads import PhotosetWriter
from worker.build import BuildConfig
from worker.pipeline import Pipeline, Stage, hash_files

PER_IMAGE = ("densify", "superpixels")
PART_S = 0.05
"""Time each part takes (so that part time shows in the stage timings)."""


@dataclass
class SmallBuild:
    """`run_build` / `make_pipeline` over a three-stage pipeline: ingest, then two per-image stages."""

    storage: Storage
    computed: list[tuple[str, int]] = field(default_factory=list)
    """(stage, image) of every part computed, in order."""
    calls: list[dict[str, Any]] = field(default_factory=list)
    """The arguments of every run_build / make_pipeline call."""
    seen: list[tuple[str, str | None, float]] = field(default_factory=list)
    """(part's stage, the job record's stage, its progress) while each part ran."""
    fail_once: set[tuple[str, int]] = field(default_factory=set)
    """Parts that raise a transient error the first time."""
    manifest: Any = "default"
    job_id: str = ""
    claim_owners: list[str | None] = field(default_factory=list)
    """The owner in the part's claim file while each part ran."""
    pipeline_error: Exception | None = None
    part_delay_s: float = 0.0
    """How long a part runs before it looks at its claim (past a claim renewal, when longer)."""

    def _part(self, stage: str) -> Callable[..., float]:
        def per_image(_config: Any, i: int, ingest: list[Path]) -> float:
            self.computed.append((stage, i))
            time.sleep(self.part_delay_s)
            if self.job_id:
                rec = self.storage.get_job(self.job_id)
                self.seen.append((stage, rec["stage"], float(rec["progress"])))
                claim = self.storage.job_dir(self.job_id) / "claims" / f"{stage}-{i:04d}.json"
                self.claim_owners.append(json.loads(claim.read_text())["owner"] if claim.exists() else None)
            if (stage, i) in self.fail_once:
                self.fail_once.discard((stage, i))
                raise ConnectionResetError(f"{stage} part {i}: connection to the GPU host lost")
            time.sleep(PART_S)
            return float(cv2.imread(str(ingest[i])).mean())

        return per_image

    def make_pipeline(
        self,
        photos_dir: Path,
        out_dir: Path,
        cameras_file: Path | None = None,
        config: BuildConfig | None = None,
        until: str | None = None,
        progress: Callable[[str, float], None] | None = None,
    ) -> Pipeline:
        self.calls.append({"photos_dir": photos_dir, "out_dir": out_dir, "cameras_file": cameras_file,
                           "config": config})  # fmt: skip
        if self.pipeline_error is not None:
            raise self.pipeline_error
        photos = sorted(photos_dir.iterdir())
        stages = [Stage("ingest", None, deps=("photos",), run=lambda _c, photos: list(photos))]
        for name in PER_IMAGE:
            stages.append(
                Stage(
                    name,
                    None,
                    deps=("ingest",),
                    per_image=self._part(name),
                    merge=lambda _c, parts, ingest: list(parts),
                    count=lambda ingest: len(ingest),
                )
            )
        return Pipeline(
            stages=stages,
            cache_dir=out_dir / "cache",
            source_key=hash_files(photos),
            inputs={"photos": photos},
            progress=progress or (lambda _s, _f: None),
        )

    def run_build(
        self,
        photos_dir: Path,
        out_dir: Path,
        cameras_file: Path | None = None,
        config: BuildConfig | None = None,
        until: str | None = None,
        progress: Callable[[str, float], None] | None = None,
        on_pipeline: Callable[[Pipeline], None] | None = None,
    ) -> Any:
        out_dir.mkdir(parents=True, exist_ok=True)
        pipe = self.make_pipeline(photos_dir, out_dir, cameras_file, config, until, progress)
        if on_pipeline:
            on_pipeline(pipe)
        results = pipe.run()
        manifest = {"images": [p.name for p in results["ingest"]], "timings": dict(pipe.timings)}
        (out_dir / "manifest.json").write_text(json.dumps(manifest))
        return manifest if self.manifest == "default" else self.manifest


@pytest.fixture
def tasks(tmp_path: Path) -> Tasks:
    # in the worker thread: these tests watch the runner itself (job processes: test_isolation.py)
    settings = Settings(
        storage=tmp_path / "st", job_lease_s=5, job_max_attempts=2, part_claim_s=1, job_isolation="thread"
    )
    return make_tasks(settings, MemoryHuey("build-jobs", results=False))


@pytest.fixture
def build(tasks: Tasks, monkeypatch: pytest.MonkeyPatch) -> SmallBuild:
    small = SmallBuild(tasks.runner.storage)
    monkeypatch.setattr(runner_module, "run_build", small.run_build)
    monkeypatch.setattr(runner_module, "make_pipeline", small.make_pipeline)
    return small


def _jpeg(width: int, height: int, value: int) -> bytes:
    return cv2.imencode(".jpg", np.full((height, width, 3), value, np.uint8))[1].tobytes()


def _photoset(storage: Storage, cameras: bool = False, name: str | None = "street") -> str:
    w = PhotosetWriter(storage, 1 << 30, 100, 100)
    w.add_file("a.jpg", io.BytesIO(_jpeg(200, 100, 40)))  # the first photo: the thumbnail's
    w.add_file("b.jpg", io.BytesIO(_jpeg(64, 48, 120)))
    w.add_file("c.jpg", io.BytesIO(_jpeg(64, 48, 200)))
    if cameras:
        w.add_file("cameras.json", io.BytesIO(b'{"images": []}'))
    return str(w.publish(name)["id"])


def _job(storage: Storage, photoset_id: str, build: SmallBuild, **options: Any) -> str:
    rec = new_job_record("build", options=options, photoset_id=photoset_id)
    storage.create_job(rec)
    build.job_id = rec["id"]
    return str(rec["id"])


def _queued(tasks: Tasks) -> list[tuple[str, tuple[Any, ...]]]:
    out = []
    while (task := tasks.huey.dequeue()) is not None:
        out.append((task.name, task.args))
    return out


def _all_parts() -> list[tuple[str, int]]:
    return [(stage, i) for stage in PER_IMAGE for i in range(3)]


def test_a_build_fans_out_its_parts_and_publishes_the_dataset(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    pid = _photoset(storage)
    jid = _job(storage, pid, build)
    tasks.runner.run_job(jid)

    rec = storage.get_job(jid)
    assert rec["state"] == "succeeded", rec["error"]
    assert (rec["stage"], rec["progress"], rec["dataset_id"], rec["attempts"]) == ("done", 1.0, jid, 1)
    assert build.computed == _all_parts()  # every part once, by this coordinator (no other worker)
    # every part was offered to other workers too, stage by stage
    assert _queued(tasks) == [("ibr.part", (jid, stage, i)) for stage, i in _all_parts()]
    claims = storage.job_dir(jid) / "claims"
    assert sorted(p.name for p in claims.iterdir()) == [f"{s}-{i:04d}.done" for s, i in _all_parts()]

    # while its parts ran, the record named the stage, and its progress only grew, below 1
    assert [stage for stage, _, _ in build.seen] == [stage for stage, _ in _all_parts()]
    assert all(part_stage == record_stage for part_stage, record_stage, _ in build.seen)
    progress = [p for _, _, p in build.seen]
    assert progress == sorted(progress) and progress[-1] < 1.0 and progress[0] > 0.0
    assert progress[-1] > progress[2]  # superpixels comes after densify in the stage order

    # a per-image stage's time includes its parts (they ran before the merge), in the record too
    for stage in PER_IMAGE:
        assert rec["timings"][stage] >= 3 * PART_S
    dataset = storage.get_dataset(jid)
    assert (dataset["id"], dataset["job_id"], dataset["photoset_id"]) == (jid, jid, pid)
    assert dataset["name"] == "street" and dataset["n_images"] == 3  # the photoset's name by default
    assert dataset["timings"] == rec["timings"] and dataset["created_ms"] <= now_ms()
    thumb = cv2.imread(str(storage.dataset_dir(jid) / "thumbnail.jpg"))
    assert thumb.shape == (160, 320, 3)  # a.jpg, 200×100, at 320 px wide
    assert abs(float(thumb.mean()) - 40) < 3


def test_options_reach_the_build(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    pid = _photoset(storage, cameras=True)
    jid = _job(storage, pid, build, set=["superpixels.region_size=30"], name="my walk")
    tasks.runner.run_job(jid)
    assert storage.get_job(jid)["state"] == "succeeded"
    (call,) = build.calls
    assert call["photos_dir"] == storage.photoset_dir(pid) / "photos"
    assert call["out_dir"] == storage.job_dir(jid) / "build"
    assert call["cameras_file"] == storage.photoset_dir(pid) / "cameras.json"  # use_known_cameras: default
    assert call["config"].for_stage("superpixels").region_size == 30
    assert storage.get_dataset(jid)["name"] == "my walk"


@pytest.mark.parametrize("cameras, use_known", [(True, False), (False, True)])
def test_cameras_are_used_only_when_uploaded_and_wanted(
    tasks: Tasks, build: SmallBuild, cameras: bool, use_known: bool
) -> None:
    storage = tasks.runner.storage
    jid = _job(storage, _photoset(storage, cameras=cameras), build, use_known_cameras=use_known)
    tasks.runner.run_job(jid)
    assert storage.get_job(jid)["state"] == "succeeded" and build.calls[0]["cameras_file"] is None


def test_a_photoset_without_a_name_names_the_dataset_by_its_job(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    pid = _photoset(storage)
    meta_path = storage.photoset_dir(pid) / "photoset.json"
    meta = json.loads(meta_path.read_text())
    del meta["name"]  # as stored by an older version
    meta_path.write_text(json.dumps(meta))
    jid = _job(storage, pid, build)
    tasks.runner.run_job(jid)
    assert storage.get_dataset(jid)["name"] == jid


def test_a_deleted_photoset_fails_the_job_saying_so(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    pid = _photoset(storage)
    jid = _job(storage, pid, build)
    storage.delete_photoset(pid)
    tasks.runner.run_job(jid)
    rec = storage.get_job(jid)
    assert rec["state"] == "failed" and rec["error"] == f"photoset {pid} no longer exists"
    assert build.calls == [] and storage.list_datasets() == []


def test_a_build_without_a_manifest_fails_the_job(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    build.manifest = None
    jid = _job(storage, _photoset(storage), build)
    tasks.runner.run_job(jid)
    rec = storage.get_job(jid)
    assert (rec["state"], rec["error"]) == ("failed", "the build produced no manifest")
    assert storage.list_datasets() == []


def test_a_retry_resumes_from_the_parts_already_done(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    jid = _job(storage, _photoset(storage), build)
    build.fail_once = {("superpixels", 1)}
    with pytest.raises(RetryJob):  # transient: huey retries the task
        tasks.runner.run_job(jid)
    assert storage.get_job(jid)["state"] == "queued"
    assert build.computed == [*_all_parts()[:5]]  # densify 0-2, superpixels 0-1 (which failed)
    assert not (storage.job_dir(jid) / "claims" / "superpixels-0001.json").exists()  # claim released
    _queued(tasks)

    tasks.runner.run_job(jid)  # huey's retry
    rec = storage.get_job(jid)
    assert rec["state"] == "succeeded" and rec["attempts"] == 2
    assert build.computed[5:] == [("superpixels", 1), ("superpixels", 2)]  # only what was left
    assert _queued(tasks) == [("ibr.part", (jid, "superpixels", 1)), ("ibr.part", (jid, "superpixels", 2))]
    assert rec["timings"]["densify"] == 0.0  # cached this time: no part time added to it
    assert rec["timings"]["superpixels"] >= 2 * PART_S


def test_a_single_pending_part_is_not_offered_to_other_workers(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    jid = _job(storage, _photoset(storage), build)
    build.fail_once = {("superpixels", 2)}
    with pytest.raises(RetryJob):
        tasks.runner.run_job(jid)
    _queued(tasks)
    tasks.runner.run_job(jid)
    assert storage.get_job(jid)["state"] == "succeeded"
    assert build.computed[-1] == ("superpixels", 2) and _queued(tasks) == []  # computed here, not enqueued


def test_a_part_claimed_by_a_live_worker_is_waited_for_then_taken_over(
    tasks: Tasks, build: SmallBuild
) -> None:
    storage = tasks.runner.storage
    jid = _job(storage, _photoset(storage), build)
    claim = storage.job_dir(jid) / "claims" / "densify-0001.json"
    claim.parent.mkdir(parents=True)
    claim.write_text(json.dumps({"owner": "other:9:9", "expires_ms": now_ms() + 600}))
    t0 = time.monotonic()
    tasks.runner.run_job(jid)
    assert storage.get_job(jid)["state"] == "succeeded"
    assert time.monotonic() - t0 >= 0.5  # it waited for the other worker's claim to go stale
    assert build.computed[:3] == [("densify", 0), ("densify", 2), ("densify", 1)]  # then took it over
    assert sorted(build.computed) == sorted(_all_parts())


def _running_job(tasks: Tasks, build: SmallBuild, **options: Any) -> str:
    storage = tasks.runner.storage
    jid = _job(storage, _photoset(storage, cameras=True), build, **options)
    storage.update_job(
        jid, lambda r: r.update(state="running", lease={"owner": "coordinator:1:1", "expires_ms": 2e13})
    )
    return jid


def test_a_part_task_computes_its_part_for_a_running_job(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    jid = _running_job(tasks, build, set=["superpixels.region_size=30"], use_known_cameras=False)
    tasks.runner.run_part(jid, "densify", 1)
    assert build.computed == [("densify", 1)]
    claims = storage.job_dir(jid) / "claims"
    assert sorted(p.name for p in claims.iterdir()) == ["densify-0001.done"]  # claim released
    (call,) = build.calls
    pid = storage.get_job(jid)["photoset_id"]
    assert call["out_dir"] == storage.job_dir(jid) / "build"  # the coordinator's cache
    assert call["photos_dir"] == storage.photoset_dir(pid) / "photos"
    assert call["cameras_file"] is None and call["config"].for_stage("superpixels").region_size == 30
    # the coordinator finds the part cached: computed once in all
    storage.update_job(jid, lambda r: r.update(state="queued", lease=None))
    tasks.runner.run_job(jid)
    assert storage.get_job(jid)["state"] == "succeeded"
    assert sorted(build.computed) == sorted(_all_parts())


def test_a_part_task_uses_the_uploaded_cameras(tasks: Tasks, build: SmallBuild) -> None:
    jid = _running_job(tasks, build)
    tasks.runner.run_part(jid, "densify", 0)
    pid = tasks.runner.storage.get_job(jid)["photoset_id"]
    assert build.calls[0]["cameras_file"] == tasks.runner.storage.photoset_dir(pid) / "cameras.json"


def test_a_part_task_skips_parts_done_or_claimed_and_jobs_not_running(
    tasks: Tasks, build: SmallBuild
) -> None:
    storage = tasks.runner.storage
    jid = _running_job(tasks, build)
    claims = storage.job_dir(jid) / "claims"
    claims.mkdir(parents=True)
    (claims / "densify-0000.done").touch()
    tasks.runner.run_part(jid, "densify", 0)  # done already
    (claims / "densify-0001.json").write_text(
        json.dumps({"owner": "other:2:2", "expires_ms": now_ms() + 60_000})
    )
    tasks.runner.run_part(jid, "densify", 1)  # claimed by a live worker
    assert json.loads((claims / "densify-0001.json").read_text())["owner"] == "other:2:2"
    tasks.runner.run_part("0" * 16, "densify", 2)  # no such job
    storage.update_job(jid, lambda r: r.update(state="succeeded", lease=None))
    tasks.runner.run_part(jid, "densify", 2)  # not running (any more)
    assert build.computed == [] and build.calls == []
    assert sorted(p.name for p in claims.iterdir()) == ["densify-0000.done", "densify-0001.json"]


def test_a_failing_part_task_leaves_the_part_to_the_coordinator(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    jid = _running_job(tasks, build)
    build.fail_once = {("densify", 2)}
    tasks.runner.run_part(jid, "densify", 2)  # logged, not raised: a part task never fails the job
    assert build.computed == [("densify", 2)]
    assert (
        not (storage.job_dir(jid) / "claims").exists()
        or list((storage.job_dir(jid) / "claims").iterdir()) == []
    )
    assert storage.get_job(jid)["state"] == "running" and storage.get_job(jid)["error"] is None


def test_claims_are_written_for_the_claim_time_and_readable(tmp_path: Path) -> None:
    settings = Settings(storage=tmp_path / "st", part_claim_s=100)
    runner = make_tasks(settings, MemoryHuey("claims", results=False)).runner
    old = os.umask(0o022)
    try:
        before = now_ms()
        assert runner._try_claim("0123456789abcdef", "densify", 3, "me:1:1")
        after = now_ms()
    finally:
        os.umask(old)
    path = runner.storage.job_dir("0123456789abcdef") / "claims" / "densify-0003.json"
    claim = json.loads(path.read_text())
    assert claim["owner"] == "me:1:1"
    assert before + 100_000 <= claim["expires_ms"] <= after + 100_000
    assert path.stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize(
    "content", ["not json", json.dumps({"owner": "dead:1:1"}), json.dumps({"owner": "x", "expires_ms": 0})]
)
def test_an_unreadable_or_expired_claim_is_taken_over(tmp_path: Path, content: str) -> None:
    runner = make_tasks(Settings(storage=tmp_path / "st"), MemoryHuey("c", results=False)).runner
    path = runner._claim_path("0123456789abcdef", "sky", 0)
    path.parent.mkdir(parents=True)
    path.write_text(content)
    assert runner._try_claim("0123456789abcdef", "sky", 0, "me:1:1")
    assert json.loads(path.read_text())["owner"] == "me:1:1"


def test_a_live_claim_of_another_worker_is_respected(tmp_path: Path) -> None:
    runner = make_tasks(Settings(storage=tmp_path / "st"), MemoryHuey("c", results=False)).runner
    path = runner._claim_path("0123456789abcdef", "sky", 0)
    path.parent.mkdir(parents=True)
    far = now_ms() + 10_000
    path.write_text(json.dumps({"owner": "other:1:1", "expires_ms": far}))
    assert not runner._try_claim("0123456789abcdef", "sky", 0, "me:1:1")
    assert path == runner.storage.job_dir("0123456789abcdef") / "claims" / "sky-0000.json"


def test_a_part_task_claims_its_part_as_this_worker(tasks: Tasks, build: SmallBuild) -> None:
    jid = _running_job(tasks, build)
    tasks.runner.run_part(jid, "superpixels", 2)
    assert build.claim_owners == [runner_module.worker_id()]  # host:pid:thread of this worker


def test_a_part_task_whose_pipeline_fails_releases_its_claim(tasks: Tasks, build: SmallBuild) -> None:
    storage = tasks.runner.storage
    jid = _running_job(tasks, build)
    build.pipeline_error = FileNotFoundError("photos folder gone")
    tasks.runner.run_part(jid, "densify", 1)  # logged, left to the coordinator
    claims = storage.job_dir(jid) / "claims"
    assert build.computed == [] and list(claims.iterdir()) == []


def _photo(path: Path, width: int, height: int, value: int = 100) -> None:
    cv2.imwrite(str(path), np.full((height, width, 3), value, np.uint8))


def test_the_thumbnail_is_the_first_readable_photo_at_320_px(tmp_path: Path) -> None:
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "a.jpg").write_bytes(b"not a photo")  # unreadable: skipped
    _photo(photos / "b.jpg", 400, 300, value=60)
    _photo(photos / "c.jpg", 200, 200, value=200)
    out = tmp_path / "thumb.jpg"
    runner_module.write_thumbnail(photos, out)
    im = cv2.imread(str(photos / "b.jpg"))
    expected = cv2.imencode(".jpg", cv2.resize(im, (320, 240), interpolation=cv2.INTER_AREA),
                            [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()  # fmt: skip
    assert out.read_bytes() == expected  # b.jpg, area-resampled to 320×240, JPEG quality 85


@pytest.mark.parametrize(("size", "thumb"), [((2000, 4), (1, 320)), ((1, 1), (320, 320))])
def test_extreme_photos_give_a_thumbnail_of_at_least_one_row(
    tmp_path: Path, size: tuple[int, int], thumb: tuple[int, int]
) -> None:
    photos = tmp_path / "photos"
    photos.mkdir()
    _photo(photos / "a.png", *size)
    runner_module.write_thumbnail(photos, tmp_path / "t.jpg")
    assert cv2.imread(str(tmp_path / "t.jpg")).shape[:2] == thumb


def test_no_readable_photo_means_no_thumbnail(tmp_path: Path) -> None:
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "a.jpg").write_bytes(b"junk")
    runner_module.write_thumbnail(photos, tmp_path / "t.jpg")
    assert not (tmp_path / "t.jpg").exists()


def test_a_renewed_part_claim_still_names_this_worker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = Settings(
        storage=tmp_path / "st", part_claim_s=0.3, job_isolation="thread"
    )  # renewed every 0.1 s
    tasks = make_tasks(settings, MemoryHuey("renewal", results=False))
    small = SmallBuild(tasks.runner.storage, part_delay_s=0.25)
    monkeypatch.setattr(runner_module, "make_pipeline", small.make_pipeline)
    jid = _running_job(tasks, small)
    before = now_ms()
    tasks.runner.run_part(jid, "densify", 0)
    assert small.claim_owners == [runner_module.worker_id()]
    assert small.computed == [("densify", 0)] and now_ms() - before >= 250
