"""How hard is each perturbed robot of a BO setting, and where on the feature map do its walkers lie?

For chosen runs (robots) of a setting, simulates the same random sample of the shipped map's
grid on that run's perturbed ``hardware`` robot and prints the fraction that walks, by bin of
the simulated DoG φ_sim, with the median parameters of the walkers. This is what a method can
at best exploit: if a robot's walkers lie at other φ_sim than the map's best points, a kernel
on φ_sim must move off the map's optimum to find them.

    python scripts/robot_difficulty.py --runs 1 6 8 27 32 45 0 2 3 --n 400 --episode 10 \
        --out docs/results/robot_difficulty_5d_p06.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dogbo.bo import engine
from dogbo.maps import features as maps
from dogbo.sim import rollout
from dogbo.sim.controllers import registry
from dogbo.sim.gait import WALK_COST_THRESHOLD


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="5d")
    ap.add_argument("--level", default="hardware", help="level of the shipped map (φ_sim)")
    ap.add_argument("--perturbation", type=float, default=0.6)
    ap.add_argument("--setting-seed", type=int, default=0, help="the BO setting's seed (runs' seeds derive from it)")
    ap.add_argument("--runs", type=int, nargs="+", required=True, help="run numbers (0-based, as in the tables)")
    ap.add_argument("--n", type=int, default=400, help="grid points sampled (the same for every robot)")
    ap.add_argument("--episode", type=float, default=10.0, help="episode length, s (walked = cost < 50)")
    ap.add_argument("--bins", type=float, nargs="+", default=[10, 50, 80, 100], help="inner φ_sim bin edges")
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the numbers")
    args = ap.parse_args(argv)

    fmap = maps.shipped_map(args.controller, args.level)
    space = registry.space(args.controller)
    if min(args.runs) < 0:
        ap.error(f"--runs are 0-based run numbers, >= 0; got {min(args.runs)}")
    if not 1 <= args.n <= len(fmap.dog):
        ap.error(f"--n must be in 1..{len(fmap.dog)} (the map's size); got {args.n}")
    if args.episode <= 0:
        ap.error(f"--episode must be > 0 s; got {args.episode}")
    if args.nthread < 1:
        ap.error(f"--nthread must be at least 1; got {args.nthread}")
    # each run's robot, exactly as a BO setting with this seed draws it
    run_seeds = engine.run_seeds(engine.EngineConfig(method="random", nruns=max(args.runs) + 1, seed=args.setting_seed))
    rows = np.random.default_rng(0).choice(len(fmap.dog), args.n, replace=False)
    x, phi = space.from_unit(fmap.grid[rows]), fmap.dog[rows]
    edges = [-np.inf, *args.bins, np.inf]
    labels = [f"{a:g}..{b:g}" for a, b in zip(edges[:-1], edges[1:])]
    print(
        f"{args.n} grid points of the {args.controller} {args.level} map, {args.episode:g} s on each robot "
        f"(perturbation ±{args.perturbation:g}); share of points per φ_sim bin: "
        + ", ".join(f"{lab} {np.mean((phi > a) & (phi <= b)):.0%}" for lab, a, b in zip(labels, edges[:-1], edges[1:]))
    )
    out = {
        "controller": args.controller,
        "level": args.level,
        "perturbation": args.perturbation,
        "n": args.n,
        "episode_s": args.episode,
        "bins": labels,
        "robots": {},
    }
    for run in args.runs:
        seed = int(run_seeds[run])
        r = rollout.simulate(
            "hardware",
            args.controller,
            x,
            duration_s=args.episode,
            perturbation=args.perturbation,
            seeds=np.full(args.n, seed),
            nthread=args.nthread,
        )
        walked = r.outcome.cost < WALK_COST_THRESHOLD
        by_bin = [
            float(walked[(phi > a) & (phi <= b)].mean()) if np.any((phi > a) & (phi <= b)) else None
            for a, b in zip(edges[:-1], edges[1:])
        ]
        med = dict(zip(space.free, np.median(x[walked], axis=0).round(3).tolist())) if walked.any() else {}
        out["robots"][run] = {
            "seed": seed,
            "walked": float(walked.mean()),
            "walked_by_phi_bin": by_bin,
            "median_walker": med,
        }
        print(
            f"run {run:3d} (seed {seed}): walks {walked.mean():5.1%}; by φ_sim bin "
            + " ".join("  –  " if v is None else f"{v:4.0%}" for v in by_bin)
            + f"; median walker {med}",
            flush=True,
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(out, indent=1))
        tmp.replace(args.out)


if __name__ == "__main__":
    main()
