#!/usr/bin/env bash
# Set up .venv (scripts/setup.sh) and run the default test suite (slow tests excluded).
# Extra arguments go to pytest. pytest's exit code is this script's exit code.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. .venv/bin/activate
echo "==> python -m pytest -q -m \"not slow\" --durations=20 $*"
exec python -m pytest -q -m "not slow" --durations=20 "$@"
