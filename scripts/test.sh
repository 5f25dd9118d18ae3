#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set up .venv, then run pytest.
# Extra arguments go to pytest (e.g. -m "not slow" for the quick part only).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -q "$@"
