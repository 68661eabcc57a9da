#!/usr/bin/env bash
# Set up if needed, then run the default test suite (tests that need ../shared/data skip when it is absent).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -q "$@"
