#!/usr/bin/env bash
# The main job on a fresh machine: set up, train DaReNeRF on the bundled scene (quick preset), evaluate, render.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup_env.sh
run="${RUN_DIR:-outputs/demo/darenerf-twister}"
if [ -f "$run/config.json" ]; then resume="--resume"; else resume=""; fi
.venv/bin/darenerf-train darenerf --data scenes/twister --output-dir "$run" --preset quick $resume "$@"
.venv/bin/darenerf-eval --run "$run"
.venv/bin/darenerf-render --run "$run"
echo "done: metrics in $run/eval.json, renders in $run/renders/"
