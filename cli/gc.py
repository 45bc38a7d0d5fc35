"""`ibr gc`: remove what the storage root no longer needs (interrupted uploads, old build caches,
orphans; see server.retention), and say how much it freed. Settings come from the IBR_* environment.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from server.core.config import Settings
from server.retention import collect_garbage
from server.storage import Storage


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ibr gc", description=__doc__)
    parser.add_argument("--storage", type=Path, help="storage root (IBR_STORAGE)")
    parser.add_argument("--dry-run", action="store_true", help="list what would go; remove nothing")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    overrides: dict[str, Any] = {}
    if args.storage is not None:
        overrides["storage"] = args.storage
    settings = Settings(**overrides)
    if not Path(settings.storage).is_dir():
        parser.error(f"no storage root at {settings.storage}")
    report = collect_garbage(Storage(settings.storage), settings, dry_run=args.dry_run)
    if args.json:
        doc = {"removed": report.removed, "bytes_freed": report.bytes_freed, "dry_run": args.dry_run}
        print(json.dumps(doc))
    else:
        for path in report.removed:
            print(path)
        verb = "would free" if args.dry_run else "freed"
        print(f"{len(report.removed)} paths, {verb} {report.bytes_freed / 1e6:.1f} MB")
    return 0
