#!/usr/bin/env bash
# The main job: set up .venv, then a small slice of the paper's Figure 2 on the shipped 5-D
# maps — dogbo's recommended method, adjusted DoG, DoG, SE and random search on hardware robots
# perturbed by ±60 %, 10 runs x 10 trials each (the first 10 robots of Figure 2's cell) — and its
# figure and table (outputs/main/report.png, outputs/main/report.md).
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. .venv/bin/activate
dogbo-run -m +experiment=figure2 +hydra.sweeper.where.controller=5d +hydra.sweeper.where.perturbation=0.6 \
    runs=10 trials=10 results_dir=outputs/main/results hydra.sweep.dir=outputs/main/sweep "$@"
dogbo-report outputs/main/results --out outputs/main
