"""Tune the VNMC's nominal values with CMA-ES (how the shipped nominals were found).

Searches log-multipliers of all 50 nominal values (far outside the BO box [0.75, 1.25]) for a
controller that survives ``--seconds`` from the handover on the given levels; the fitness is the
lost survival time, a fall, the flight stop ('airborne': the stance leg vaulting the body) and the
speed error. ``--perturbed K`` also scores each candidate on K hardware robots perturbed by
``--perturbation`` (seeds from 1000, apart from the 0..49 a check uses). Prints the best multipliers; folding them into
``dogbo/sim/controllers/vnmc/params.py`` makes them the new nominal (documented in
docs/simulation.md). Needs the ``cma`` package (``pip install cma``).

    python scripts/tune_vnmc.py --levels hardware no_boom simple_gears --seconds 10 --popsize 24 --iters 40
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from dogbo.sim import rollout
from dogbo.sim.controllers import registry
from dogbo.sim.controllers.vnmc import params as P

TARGET_SPEED = 1.0


def fitness(r: rollout.Rollout, seconds: float) -> np.ndarray:
    o = r.outcome
    lost = seconds - o.duration_s
    speed = np.where(np.isfinite(o.mean_speed), o.mean_speed, 0.0)
    airborne = r.fall_reason == "airborne"
    return 10.0 * lost / seconds + np.abs(speed - TARGET_SPEED) + 5.0 * (o.status != "walked") + 0.5 * airborne


def main() -> None:
    import cma

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["no_boom"])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--popsize", type=int, default=32)
    ap.add_argument("--iters", type=int, default=40)
    ap.add_argument("--sigma", type=float, default=0.3)
    ap.add_argument("--start", type=str, default="", help="JSON file of start multipliers (50)")
    ap.add_argument("--fix", nargs="*", default=[], help="parameter names kept at their start value")
    ap.add_argument("--out", type=str, default="tune_vnmc.json")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--robust",
        type=int,
        default=0,
        help="also score each candidate by K fixed multipliers in [0.75, 1.25] around it (first level)",
    )
    ap.add_argument("--perturbed", type=int, default=0, help="also score on K perturbed hardware robots")
    ap.add_argument("--perturbation", type=float, default=0.2)
    ap.add_argument("--check-seconds", type=float, default=0.0, help="episode of --robust/--perturbed (0: --seconds)")
    args = ap.parse_args()
    check_s = args.check_seconds or args.seconds
    # a wide box for the search only; the registered 50d box stays [0.75, 1.25]
    registry.CONTROLLERS["50d"] = dataclasses.replace(P.SPACE, lower=np.full(50, 0.02), upper=np.full(50, 50.0))
    x0 = np.zeros(50) if not args.start else np.log(np.array(json.load(open(args.start))["mult"]))
    free = np.array([n not in args.fix for n in P.NAMES])
    es = cma.CMAEvolutionStrategy(x0[free], args.sigma, {"popsize": args.popsize, "seed": args.seed, "verbose": -9})
    best = (np.inf, x0)
    if args.robust:
        from scipy.stats import qmc

        box = 0.75 + 0.5 * qmc.Sobol(50, scramble=True, seed=args.seed).random(args.robust)
    for it in range(args.iters):
        t0 = time.perf_counter()
        xs = es.ask()
        full = np.tile(x0, (len(xs), 1))
        full[:, free] = np.array(xs)
        mult = np.clip(np.exp(full), 0.02, 50.0)
        f = np.zeros(len(xs))
        info = []
        for lev in args.levels:
            r = rollout.simulate(lev, "50d", mult, duration_s=args.seconds, nthread=1)
            f += fitness(r, args.seconds)
            info.append(f"{lev}: walk {r.outcome.walked.mean():.2f} t {r.outcome.duration_s.mean():.2f}")
        if args.robust:
            k = args.robust
            pert = np.repeat(mult, k, axis=0) * np.tile(box, (len(xs), 1))
            r = rollout.simulate(args.levels[0], "50d", pert, duration_s=check_s, nthread=1)
            fr = fitness(r, check_s).reshape(len(xs), k).mean(1)
            f += 2.0 * fr
            info.append(f"box walk {r.outcome.walked.mean():.3f}")
        if args.perturbed:
            k = args.perturbed
            seeds = np.tile(1000 + np.arange(k), len(xs))
            r = rollout.simulate(
                "hardware",
                "50d",
                np.repeat(mult, k, axis=0),
                duration_s=check_s,
                perturbation=args.perturbation,
                seeds=seeds,
                nthread=1,
            )
            fp = fitness(r, check_s).reshape(len(xs), k).mean(1)
            f += fp
            info.append(f"perturbed walk {r.outcome.walked.mean():.3f}")
        es.tell(xs, list(f))
        i = int(np.argmin(f))
        if f[i] < best[0]:
            best = (float(f[i]), full[i].copy())
            json.dump(
                {"fitness": best[0], "mult": np.exp(best[1]).tolist(), "names": list(P.NAMES)},
                open(args.out, "w"),
                indent=1,
            )
        print(
            f"iter {it}: best {f.min():.3f} mean {f.mean():.3f} overall {best[0]:.3f} | {' | '.join(info)} "
            f"| {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    print(json.dumps(dict(zip(P.NAMES, np.round(np.exp(best[1]), 3).tolist()))))


if __name__ == "__main__":
    sys.exit(main())
