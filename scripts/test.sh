#!/usr/bin/env bash
# Set up (with the test extras) and run the whole test suite.
# The tests run on every core, at most 4 (pytest-xdist, each test handed to the next free worker): most of their
# time is single-threaded work (importing torch in trainer subprocesses, steps on tiny tensors).
# DARENERF_TEST_WORKERS=N sets the number of workers; 1 runs every test in this one process.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup_env.sh test
workers="${DARENERF_TEST_WORKERS:-$(.venv/bin/python -c 'import os; print(min(4, len(os.sched_getaffinity(0))))')}"
if [ "$workers" -gt 1 ]; then
  exec .venv/bin/python -m pytest -q -n "$workers" --dist worksteal "$@"
fi
exec .venv/bin/python -m pytest -q -p no:xdist "$@"
