#!/usr/bin/env bash
# `make demo`: generate a synthetic street on first run, then serve it: `ibr serve` uploads the scene
# into its storage, builds it with the embedded queue consumer (once; later runs reuse the dataset)
# and prints the URL with a dev token for the browser. Stop with Ctrl-C.
#   IBR_DEMO_PRESET=tiny bash scripts/demo.sh   # a faster, smaller scene
#   IBR_DEMO_PORT=8080 / IBR_DEMO_HOST=0.0.0.0  # where to listen (default 127.0.0.1:8000)
set -euo pipefail
cd "$(dirname "$0")/.."
preset="${IBR_DEMO_PRESET:-street}"
mkdir -p data
[ -f "data/$preset/cameras.json" ] || .venv/bin/ibr synth "$preset" "data/$preset"
exec .venv/bin/ibr serve --host "${IBR_DEMO_HOST:-127.0.0.1}" --port "${IBR_DEMO_PORT:-8000}" \
    --storage data/ibr-storage --seed-scene "data/$preset"
