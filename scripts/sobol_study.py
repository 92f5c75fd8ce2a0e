"""Sobol study of the simulation foundation: walking fraction, DoG walker/faller AUROC, and how
the cheaper fidelity levels' DoG maps correlate with ``hardware`` on the same sample.

    python scripts/sobol_study.py --n 2000 --controllers 5d 9d --out docs/results/sobol_study.json
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import stats
from scipy.stats import qmc

from dogbo.sim import rollout
from dogbo.sim.controllers import registry
from dogbo.sim.robot import LEVELS


def auroc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` separating ``labels`` (Mann-Whitney U)."""
    labels = labels.astype(bool)
    npos, nneg = labels.sum(), (~labels).sum()
    if npos == 0 or nneg == 0:
        return float("nan")
    ranks = stats.rankdata(scores)
    return float((ranks[labels].sum() - npos * (npos + 1) / 2) / (npos * nneg))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--controllers", nargs="+", default=["5d", "9d"])
    ap.add_argument("--duration", type=float, default=rollout.MAP_EPISODE_S)
    ap.add_argument("--chunk", type=int, default=1000)
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/results/sobol_study.json"))
    args = ap.parse_args()

    report = {"n": args.n, "duration_s": args.duration, "seed": args.seed, "controllers": {}}
    for ctrl in args.controllers:
        space = registry.space(ctrl)
        with warnings.catch_warnings():  # Sobol balance is best at powers of 2; any n is fine here
            warnings.simplefilter("ignore", UserWarning)
            x = space.from_unit(qmc.Sobol(space.dim, scramble=True, seed=args.seed).random(args.n))
        per_level = {}
        for level in LEVELS:
            t0 = time.perf_counter()
            dogs, walked, reasons, steps = [], [], [], 0
            for i in range(0, args.n, args.chunk):
                r = rollout.simulate(level, ctrl, x[i : i + args.chunk], duration_s=args.duration, nthread=args.nthread)
                dogs.append(r.outcome.dog)
                walked.append(r.outcome.walked)
                reasons.append(r.fall_reason)
                steps += r.sim_steps
            wall = time.perf_counter() - t0
            dog, walk = np.concatenate(dogs), np.concatenate(walked)
            why, counts = np.unique(np.concatenate(reasons), return_counts=True)
            per_level[level] = {"dog": dog, "walked": walk}
            report["controllers"].setdefault(ctrl, {})[level] = {
                "walking_fraction": float(walk.mean()),
                "dog_auroc": auroc(walk, dog),
                "dog_median": float(np.median(dog)),
                "dog_max": float(dog.max()),
                "fraction_dog_above_10": float((dog > 10).mean()),
                "end_reasons": {str(k) or "survived": int(v) for k, v in zip(why, counts)},
                "wall_s": wall,
                "sim_steps_per_s": steps / wall,
            }
            print(ctrl, level, json.dumps(report["controllers"][ctrl][level]), flush=True)
        hw = per_level["hardware"]["dog"]
        for level in ("simple_gears", "no_boom"):
            d = per_level[level]["dog"]
            entry = report["controllers"][ctrl][level]
            entry["pearson_vs_hardware"] = float(stats.pearsonr(d, hw)[0])
            entry["spearman_vs_hardware"] = float(stats.spearmanr(d, hw)[0])
            entry["walk_agreement_vs_hardware"] = float(
                (per_level[level]["walked"] == per_level["hardware"]["walked"]).mean()
            )
            print(ctrl, level, "pearson", entry["pearson_vs_hardware"], "spearman", entry["spearman_vs_hardware"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(report, indent=2))
    tmp.replace(args.out)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
