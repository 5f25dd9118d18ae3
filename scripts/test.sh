#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set up .venv and the browser (Debian's chromium),
# lint with ruff, then run pytest.
# Extra arguments go to pytest (e.g. -m "not slow" for the quick part only).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/setup-browser.sh
.venv/bin/ruff check --quiet . || { echo "ruff found problems (see above)" >&2; exit 1; }
exec .venv/bin/python -m pytest -q "$@"
