#!/usr/bin/env bash
# The main job: generate a synthetic street, build its warp dataset, write a preview.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p data
[ -f data/street/cameras.json ] || .venv/bin/ibr synth street data/street
.venv/bin/ibr build data/street/images data/street-build --cameras data/street/cameras.json
echo "built: data/street-build/manifest.json"
