"""Shared test helpers: repository paths and the real datasets beside the repo (../shared/datasets)."""

from __future__ import annotations

import os
from pathlib import Path

# Same as the `ibr` dispatcher (cli/main.py): OpenBLAS threads slow the many small products down.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATASETS = (REPO_ROOT / ".." / "shared" / "datasets").resolve()


def shared_dataset(name: str) -> Path:
    """Path of a real dataset (e.g. "fountain-P11"); skips the test with a clear message when absent."""
    path = SHARED_DATASETS / name
    if not (path / "images").is_dir():
        pytest.skip(f"real dataset {name} not found at {path} (expected ../shared/datasets beside the repo)")
    return path
