"""`ibr worker`: a standalone queue consumer (Redis mode: run one per machine sharing the storage root).

Settings come from the IBR_* environment (server.core.config.Settings); the options override them.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from server.core.config import Settings
from server.jobs.consumer import run_consumer


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ibr worker", description=__doc__)
    parser.add_argument("--storage", type=Path, help="storage root (IBR_STORAGE)")
    parser.add_argument(
        "--queue-url",
        help="redis://host:port/db (IBR_QUEUE_URL); default: SQLite queue under the storage root",
    )
    parser.add_argument("--workers", type=int, default=1, help="consumer threads (default 1)")
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides: dict[str, Any] = {}
    if args.storage is not None:
        overrides["storage"] = args.storage
    if args.queue_url:
        overrides["queue_url"] = args.queue_url
    run_consumer(Settings(**overrides), args.workers, args.parent_pid)
    return 0
