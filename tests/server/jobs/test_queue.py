"""The queue from the settings: an embedded SqliteHuey under the storage root, or RedisHuey by URL."""

from __future__ import annotations

from pathlib import Path

import pytest
from huey import RedisHuey, SqliteHuey

from server.core.config import Settings
from server.jobs.queue import make_huey, queue_description


def test_default_queue_is_sqlite_under_the_resolved_storage_root(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    settings = Settings(storage=Path("nested/storage/root"), queue_name="ibr-test")
    huey = make_huey(settings)
    assert isinstance(huey, SqliteHuey)
    assert huey.name == "ibr-test"
    assert huey.results is False  # job state lives in the records, not in huey results
    root = tmp_path / "nested" / "storage" / "root"
    assert root.is_dir()  # created, parents included
    assert huey.storage.filename == str(root / "queue.db")  # absolute: a worker may chdir
    huey.enqueue(huey.task(name="noop")(lambda: None).s())
    assert huey.pending_count() == 1 and (root / "queue.db").is_file()


def test_an_existing_storage_root_is_reused(tmp_path: Path) -> None:
    settings = Settings(storage=tmp_path / "st")
    first = make_huey(settings)
    first.enqueue(first.task(name="noop")(lambda: None).s())
    again = make_huey(settings)  # the API process and each worker all make one
    assert again.pending_count() == 1


@pytest.mark.parametrize(
    "url", ["redis://localhost:6399/2", "rediss://localhost:6399/2", "unix:///tmp/r.sock"]
)
def test_redis_urls_give_a_redis_queue_without_results(url: str, tmp_path: Path) -> None:
    huey = make_huey(Settings(storage=tmp_path / "st", queue_url=url, queue_name="shared"))
    assert isinstance(huey, RedisHuey)  # connects lazily: no server needed to build it
    assert huey.name == "shared" and huey.results is False
    assert not (tmp_path / "st").exists()  # the storage root is not the queue's business then


@pytest.mark.parametrize("url", ["http://localhost:6379", "localhost:6379", "sqlite:///q.db"])
def test_a_queue_url_that_is_not_redis_is_refused_with_the_url(url: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError) as err:
        make_huey(Settings(storage=tmp_path / "st", queue_url=url))
    assert str(err.value) == f"IBR_QUEUE_URL must be a redis:// URL, got {url!r}"


def test_description_names_the_sqlite_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert queue_description(Settings(storage=Path("st"))) == f"sqlite ({tmp_path / 'st' / 'queue.db'})"


def test_description_of_a_redis_queue_hides_the_credentials(tmp_path: Path) -> None:
    settings = Settings(storage=tmp_path, queue_url="redis://worker:s3cret@queue.example:6380/1")
    assert queue_description(settings) == "redis (queue.example:6380/1)"
    assert (
        queue_description(Settings(storage=tmp_path, queue_url="redis://q:6379/0"))
        == "redis (redis://q:6379/0)"
    )
