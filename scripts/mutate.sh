#!/usr/bin/env bash
# Mutation testing of the critical modules ([tool.mutmut] in pyproject.toml, docs/testing.md), on demand:
# `make mutate`, or `scripts/mutate.sh 'server.uploads*'` for some mutants only. Not part of `make test`.
#
# mutmut runs with one child process (the machine is shared), then this prints the per-module counts and
# the score, writes every mutant that was not killed to mutants/survivors.txt, and exits 1 when the
# score is under MIN_SCORE percent (default 80). Results are cached in mutants/: a rerun only tests the
# mutants of functions (or tests) that changed; `rm -rf mutants` first for a run from scratch.
#
# Score = killed / (killed + survived), where a timeout (the mutant made a test run past mutmut's time
# limit) and a crash of the test process count as killed, and a mutant no selected test reaches
# ("no tests") or an unexplained exit code ("suspicious") counts as survived.
set -euo pipefail
cd "$(dirname "$0")/.."
MIN_SCORE=${MIN_SCORE:-80}
MUTMUT=${MUTMUT:-.venv/bin/mutmut}
PY=${PY:-.venv/bin/python}

start=$(date +%s)
"$MUTMUT" run --max-children 1 "$@"
echo "mutmut run: $(($(date +%s) - start)) s wall clock"

"$MUTMUT" results --all true >mutants/results.txt
MIN_SCORE="$MIN_SCORE" "$PY" - <<'EOF'
"""Per-module counts and score from `mutmut results --all true`; survivors with their line and change."""
import json
import os
import re
import sys
from collections import Counter, defaultdict
from pathlib import Path

from mutmut.configuration import config
from mutmut.mutation.diff_apply import get_diff_for_mutant

KILLED = {"killed", "timeout", "segfault"}
SURVIVED = {"survived", "no tests", "suspicious"}

counts: dict[str, Counter[str]] = defaultdict(Counter)
status_of: dict[str, str] = {}
for line in Path("mutants/results.txt").read_text().splitlines():
    name, _, status = line.strip().rpartition(": ")
    module = re.split(r"\.x[_ǁ]", name, maxsplit=1)[0]
    counts[module][status] += 1
    status_of[name] = status

columns = ["killed", "timeout", "segfault", "survived", "no tests", "suspicious"]
print(f"\n{'module':26s} " + " ".join(f"{c:>10s}" for c in columns) + f" {'score':>7s}")
total: Counter[str] = Counter()
for module in sorted(counts):
    c = counts[module]
    total.update(c)
    k, s = sum(c[x] for x in KILLED), sum(c[x] for x in SURVIVED)
    score = f"{100 * k / (k + s):6.1f}%" if k + s else "     -"
    print(f"{module:26s} " + " ".join(f"{c[x]:10d}" for x in columns) + f" {score}")
killed, survived = sum(total[x] for x in KILLED), sum(total[x] for x in SURVIVED)
score = 100 * killed / max(killed + survived, 1)
print(f"{'all':26s} " + " ".join(f"{total[x]:10d}" for x in columns) + f" {score:6.1f}%")
unfinished = {s: n for s, n in total.items() if s not in KILLED | SURVIVED}
if unfinished:
    print(f"not scored (run incomplete?): {unfinished}")

# every mutant that was not killed: module:line, status, and the lines it changes
out = []
for src in config().source_paths:
    meta = json.loads((Path("mutants") / f"{src}.meta").read_text())
    for key in meta["exit_code_by_key"]:
        if status_of.get(key) not in SURVIVED:
            continue
        line = meta["source_span_by_key"].get(key, [0])[0]
        diff = get_diff_for_mutant(key, path=src).splitlines()[2:]
        change = " / ".join(d[0] + " " + d[1:].strip() for d in diff if d[:1] in "+-")
        out.append(f"{src}:{line}\t{status_of[key]}\t{key.rsplit('.', 1)[1]}\t{change}")
Path("mutants/survivors.txt").write_text("\n".join(out) + "\n")
print(f"{len(out)} not killed: mutants/survivors.txt (module:line, status, mutant, change)")
sys.exit(1 if score < float(os.environ["MIN_SCORE"]) or unfinished else 0)
EOF
