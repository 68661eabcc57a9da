#!/usr/bin/env bash
# Set up if needed, then lint (ruff) and run the default test suite (tests that need ../shared/data skip when it is absent).
# The tests also compile the LaTeX tables: pdflatex with booktabs comes from Debian's
# texlive-latex-recommended, installed here when missing (the demo's set-up does not need it).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if ! command -v pdflatex >/dev/null 2>&1; then
    echo "[test] installing texlive-latex-recommended (pdflatex, booktabs) for the table compile test"
    if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends texlive-latex-recommended >/dev/null
fi
export I2PBENCH_REQUIRE_LATEX=1
.venv/bin/ruff check .            # the lint rules of pyproject.toml [tool.ruff]
# two workers (pytest-xdist), each test file on one of them (its module fixtures built once); the
# session fixtures (rendered and prepared data) are built once and shared by both workers through a
# file lock (tests/conftest.py: built_once)
exec .venv/bin/python -m pytest -q -n 2 --dist loadfile "$@"
