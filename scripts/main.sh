#!/usr/bin/env bash
# The main job: set up .venv, then a small end-to-end comparison on the shipped 5-D maps —
# SE against adjusted DoG on hardware robots perturbed by ±60 %, 10 runs x 15 trials each —
# and its figure and table (outputs/main/report.png, outputs/main/report.md).
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. .venv/bin/activate
dogbo-run -m method=se,adjusted_dog perturbation=0.6 runs=10 trials=15 \
    results_dir=outputs/main/results "$@"
dogbo-report outputs/main/results --out outputs/main
