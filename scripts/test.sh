#!/usr/bin/env bash
# Set up (with the test extras) and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup_env.sh test
exec .venv/bin/python -m pytest -q "$@"
