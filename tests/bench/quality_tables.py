"""Turn `ibr eval --json` reports into the markdown tables of docs/benchmarks.md.

    .venv/bin/python tests/bench/quality_tables.py NAME=REPORT.json [NAME=REPORT.json ...]

Per report: one table of the per-mode means (leave-one-out rows, and one table per novel-view group
when present), the best value of each column in bold, and the command that produced it.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

COLUMNS = (
    ("psnr", "PSNR", 2),
    ("ssim", "SSIM", 4),
    ("psnr_covered", "PSNR cov.", 2),
    ("ssim_covered", "SSIM cov.", 4),
    ("coverage", "coverage", 3),
    ("ssim_common", "SSIM common", 4),
)


def _fmt(v: Any, digits: int, best: bool) -> str:
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        return "—"
    s = f"{v:.{digits}f}"
    return f"**{s}**" if best else s


def table(entries: dict[str, dict[str, Any]], timing: dict[str, Any] | None = None) -> list[str]:
    """Markdown rows for {mode: means}; bold marks the best mode per column; columns no mode has are
    left out."""

    def finite(v: Any) -> bool:
        return isinstance(v, (int, float)) and math.isfinite(v)

    cols = [c for c in COLUMNS if any(finite(m.get(c[0])) for m in entries.values())]
    head = "| mode | " + " | ".join(c[1] for c in cols) + (" | ms/frame 800×600 |" if timing else " |")
    lines = [head, "|" + "---|" * (len(cols) + 1 + (1 if timing else 0))]
    best = {}
    for key, _, _ in cols:
        vals = [m[key] for m in entries.values() if finite(m.get(key))]
        best[key] = max(vals) if vals else None
    for mode, m in entries.items():
        cells = [_fmt(m.get(k), d, m.get(k) == best[k]) for k, _, d in cols]
        row = f"| {mode} | " + " | ".join(cells)
        if timing:
            t = timing.get(mode, {})
            ms = t.get("frame_ms_median_800x600")
            row += f" | {ms:.0f} ({t.get('frame_ms_backend', '?')})" if finite(ms) else " | —"
        lines.append(row + " |")
    return lines


def report_tables(name: str, rep: dict[str, Any]) -> str:
    out = [
        f"### {name}",
        "",
        f"`{rep.get('command', '?')}` — {rep.get('protocol', '')}, backend "
        f"{rep.get('backend', '?')}, {rep.get('n_images', '?')} photos",
        "",
    ]
    groups = rep.get("by_kind", {})
    loo = [k for k in groups if k.startswith("leave_one_out")]
    for k in loo:
        out += [f"Leave-one-out ({groups[k][next(iter(groups[k]))]['n_views']} views):", ""]
        out += table(groups[k], rep["modes"]) + [""]
    for k, entries in groups.items():
        if k in loo:
            continue
        n = entries[next(iter(entries))]["n_views"]
        out += [f"Novel views, {k} ({n} views):", ""] + table(entries) + [""]
    return "\n".join(out)


def main(argv: list[str]) -> int:
    for arg in argv:
        name, _, path = arg.partition("=")
        rep = json.loads(Path(path).read_text(encoding="utf-8"))
        print(report_tables(name, rep))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
