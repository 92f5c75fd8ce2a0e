"""Where IT&E is strong and where it suffers: its maps' transfer to hardware and its BO traces.

For each level's shipped (or given) 5-D behaviour map, re-simulates every elite for 30 s on the
unperturbed ``hardware`` robot and prints how many of the elites that walk in simulation walk on
hardware, and how well the simulated cost ranks the hardware cost (Spearman). From a results
directory (``dogbo-run`` tables) it prints, per method and map level, the fraction of runs walked
by trials 1, 3, 5, 10 and 30, and, for ``ite``, how the prior (simulated) cost of the cells it
tried compares with what hardware gave.

    python scripts/ite_study.py docs/results/ite_5d_p02 --levels simple_gears no_boom \
        --json docs/results/ite_5d_p02/ite_study.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

from dogbo.maps import elites
from dogbo.results import report
from dogbo.sim import rollout


def transfer(level: str, nthread: int, max_elites: int | None = None) -> dict:
    """Re-simulate the level's elites (all, or a seeded sample of ``max_elites``) on hardware."""
    emap = elites.shipped_elites("5d", level)
    rows = np.arange(len(emap))
    if max_elites is not None and max_elites < len(rows):
        rows = np.sort(np.random.default_rng(0).choice(rows, max_elites, replace=False))
    x = emap.spec.space.from_unit(emap.grid[rows])
    r = rollout.simulate("hardware", "5d", x, duration_s=rollout.HARDWARE_EPISODE_S, nthread=nthread)
    hw_cost = np.asarray(r.outcome.cost)
    sim_cost = emap.cost[rows]
    sim_walk = sim_cost < 50
    hw_walk = hw_cost < 50
    rho = spearmanr(sim_cost, hw_cost).statistic
    best = int(np.argmin(sim_cost))
    return {
        "level": level,
        "elites": len(emap),
        "resimulated": len(rows),
        "coverage": round(emap.coverage, 3),
        "walk_in_sim": int(sim_walk.sum()),
        "walk_on_hardware": int(hw_walk.sum()),
        "sim_walkers_that_walk_on_hardware": round(float(hw_walk[sim_walk].mean()), 3),
        "spearman_sim_vs_hardware_cost": round(float(rho), 3),
        "best_cell_walks_on_hardware": bool(hw_walk[best]),
    }


def traces(root: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    df = report.load_results(root)
    rows = []
    for (method, level), part in df.groupby(["method", "simulator"]):
        row = {"method": method, "map": level, "runs": part.run.nunique()}
        for k in (1, 3, 5, 10, 30):
            at = part[part.trial == k]
            row[f"walked@{k}"] = round(float(at.walked_so_far.mean()), 3) if len(at) else np.nan
        rows.append(row)
    ite = df[df.method == "ite"].dropna(subset=["cost"])
    gap = []
    for level, part in ite.groupby("simulator"):
        rho = spearmanr(part.prior_cost_0, part.cost).statistic
        first = part[part.trial == 1]
        gap.append(
            {
                "map": level,
                "tried_cells": len(part),
                "prior_walkers_that_walked": round(float((part.cost[part.prior_cost_0 < 50] < 50).mean()), 3),
                "spearman_prior_vs_hardware_cost": round(float(rho), 3),
                "trial1_walked": round(float((first.cost < 50).mean()), 3),
                "distinct_trial1_cells": int(first.grid_index.nunique()),
            }
        )
    return pd.DataFrame(rows), pd.DataFrame(gap)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path, nargs="?", help="a dogbo-run results directory")
    ap.add_argument("--levels", nargs="+", default=["simple_gears", "no_boom"])
    ap.add_argument("--no-transfer", action="store_true", help="skip re-simulating the elites on hardware")
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument(
        "--elites",
        type=int,
        default=None,
        metavar="N",
        help="re-simulate a seeded sample of N elites per level (default: all)",
    )
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    args = ap.parse_args()
    if args.elites is not None and args.elites < 2:
        ap.error(f"--elites must be at least 2 (a Spearman needs two points); got {args.elites}")
    out: dict = {}
    if not args.no_transfer:
        t = pd.DataFrame([transfer(level, args.nthread, args.elites) for level in args.levels])
        print("elites re-simulated for 30 s on unperturbed hardware:\n" + t.to_string(index=False) + "\n")
        out["transfer"] = t.to_dict(orient="records")
    if args.results is not None:
        walked, gap = traces(args.results)
        print("fraction of runs walked by trial k:\n" + walked.to_string(index=False) + "\n")
        print("ite: simulated (prior) cost of the tried cells against hardware:\n" + gap.to_string(index=False))
        out["walked"] = walked.to_dict(orient="records")
        out["ite_cells"] = gap.to_dict(orient="records")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
