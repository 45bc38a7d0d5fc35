"""Assemble the "Render quality" section of docs/benchmarks.md from `ibr eval --json` reports.

    .venv/bin/python tests/bench/quality_report.py DIR > section.md

DIR holds the reports named as in SECTIONS below (the commands that write them are in the section).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from quality_tables import table

SECTIONS = (
    ("fountain-P11", "fountain.json", "fountain-common384.json"),
    ("entry-P10", "entry.json", "entry-common384.json"),
    ("Herz-Jesus-P8", "herz.json", "herz-common384.json"),
    ("synthetic `street`", "street.json", None),
    ("synthetic `street-sky`", "street-sky.json", None),
)


def section(name: str, rep: dict, common: dict | None) -> list[str]:
    out = [f"### {name}", "", f"    .venv/bin/{rep['command']}", ""]
    groups = rep["by_kind"]
    for kind, entries in groups.items():
        n = entries[next(iter(entries))]["n_views"]
        title = (
            "Leave-one-out" if kind.startswith("leave_one_out") else f"Novel views, {kind.replace('_', ' ')}"
        )
        out += [f"{title} ({n} views):", ""]
        out += table(entries, rep["modes"] if kind.startswith("leave_one_out") else None) + [""]
    if common is not None:
        out += [f"Same pixels for every mode, at 384×256 (`{common['command']}`):", ""]
        modes = common["modes"]
        out += ["| mode | PSNR common | SSIM common | common pixels |", "|---|---|---|---|"]
        best_p = max(m["psnr_common"] for m in modes.values())
        best_s = max(m["ssim_common"] for m in modes.values())
        for mode, m in modes.items():
            p = f"{m['psnr_common']:.2f}"
            s = f"{m['ssim_common']:.4f}"
            out.append(
                f"| {mode} | {f'**{p}**' if m['psnr_common'] == best_p else p} | "
                f"{f'**{s}**' if m['ssim_common'] == best_s else s} | {m['common_fraction']:.3f} |"
            )
        out.append("")
    return out


def main(argv: list[str]) -> int:
    d = Path(argv[0])
    lines: list[str] = []
    for name, main_json, common_json in SECTIONS:
        if not (d / main_json).is_file():
            continue
        rep = json.loads((d / main_json).read_text())
        common = (
            json.loads((d / common_json).read_text()) if common_json and (d / common_json).is_file() else None
        )
        lines += section(name, rep, common)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
