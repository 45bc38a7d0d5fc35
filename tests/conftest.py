"""Shared test helpers: repository paths and the real datasets beside the repo (../shared/datasets)."""

from __future__ import annotations

import os
from pathlib import Path

# Same as the `ibr` dispatcher (cli/main.py): OpenBLAS threads slow the many small products down.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402

from cli.build import main as build_main  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATASETS = (REPO_ROOT / ".." / "shared" / "datasets").resolve()


def shared_dataset(name: str) -> Path:
    """Path of a real dataset (e.g. "fountain-P11"); skips the test with a clear message when absent."""
    path = SHARED_DATASETS / name
    if not (path / "images").is_dir():
        pytest.skip(f"real dataset {name} not found at {path} (expected ../shared/datasets beside the repo)")
    return path


@pytest.fixture(scope="session")
def fountain_package(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fountain-P11's 11 photos alone (no cameras) through the whole `ibr build` — SfM, MVS, depth
    synthesis, warp operators, package — once per test session (about 40 s on 2 cores). Tests must not
    write into it. IBR_TEST_FOUNTAIN_PACKAGE names a prebuilt package to use instead."""
    prebuilt = os.environ.get("IBR_TEST_FOUNTAIN_PACKAGE")
    if prebuilt:
        return Path(prebuilt)
    photos = shared_dataset("fountain-P11") / "images"
    out = tmp_path_factory.mktemp("fountain") / "package"
    assert build_main([str(photos), str(out)]) == 0
    return out
