#!/usr/bin/env bash
# Create .venv in the repo (if missing) and install dogbo into it, editable, with the dev extra.
# Safe to re-run: an existing .venv is reused and pip only installs what is missing.
#
# torch goes in first. A torch already in .venv (for instance your own CUDA build) is kept;
# otherwise $DOGBO_TORCH (default torch==2.13.0, the CPU build this machine has on disk) is
# installed, because a bare "torch>=2.2" resolved by pip would fetch a multi-GB CUDA build.
# The other packages are constrained to the versions in constraints.txt (verified together);
# DOGBO_CONSTRAINTS=none resolves freely instead, DOGBO_CONSTRAINTS=FILE uses another file.
# Env: PYTHON (interpreter for the venv, default python3), DOGBO_TORCH, DOGBO_CONSTRAINTS.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
PYTHON="${PYTHON:-python3}"
DOGBO_TORCH="${DOGBO_TORCH:-torch==2.13.0}"
DOGBO_CONSTRAINTS="${DOGBO_CONSTRAINTS:-constraints.txt}"

if [[ ! -x .venv/bin/python ]]; then
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
        || { echo "dogbo needs Python >= 3.11; $PYTHON is $("$PYTHON" --version 2>&1)" >&2; exit 1; }
    echo "==> creating .venv with $("$PYTHON" --version 2>&1)"
    "$PYTHON" -m venv .venv
fi
VPY=.venv/bin/python

echo "==> upgrading pip"
"$VPY" -m pip install --quiet --upgrade pip

if "$VPY" -c 'import importlib.metadata as m; m.version("torch")' >/dev/null 2>&1; then
    echo "==> keeping installed torch $("$VPY" -c 'import importlib.metadata as m; print(m.version("torch"))')"
else
    echo "==> installing $DOGBO_TORCH"
    "$VPY" -m pip install --quiet "$DOGBO_TORCH"
fi

if [[ "$DOGBO_CONSTRAINTS" == none ]]; then
    echo "==> installing dogbo (editable) with the dev extra, unconstrained"
    "$VPY" -m pip install --quiet -e ".[dev]"
else
    echo "==> installing dogbo (editable) with the dev extra, constrained by $DOGBO_CONSTRAINTS"
    "$VPY" -m pip install --quiet -c "$DOGBO_CONSTRAINTS" -e ".[dev]"
fi
echo "==> .venv ready: . .venv/bin/activate"
