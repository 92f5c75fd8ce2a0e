"""Closing the loop: does a diagnosed-and-corrected simulator make DoG-based BO walk sooner?

    python scripts/diagnose_close_loop.py [--runs 30] [--trials 15] [--out docs/results/diagnosis/close_loop]

Needs the biped-gap diagnosis (scripts/diagnose_biped_gap.py): its corrected model is
`simple_gears` plus what `dogbo diagnose` named from `hardware` recordings. The 5-D feature map
(DoG and cost on the shipped map's 20,000-point Sobol grid, 5 s episodes) is simulated on the
corrected model, in resumable shards; then DoG-based BO (`method=dog`) runs on the hardware
robots (perturbed ±20 %) once with the shipped `simple_gears` map and once with the corrected
map, same seeds. Prints and writes the walking fractions by trial.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from dogbo.bo import engine
from dogbo.bo.methods.base import SettingData
from dogbo.experiment import Setting, hardware
from dogbo.maps.features import shipped_map
from dogbo.sim import rollout
from dogbo.sim.controllers import registry
from dogbo.sim.gait import WALK_COST_THRESHOLD

MAP_EPISODE_S = 5.0


def corrected_map(model_path: Path, grid: np.ndarray, cache: Path, shard: int = 2000) -> dict[str, np.ndarray]:
    """DoG and cost of every grid point on the corrected model (cached per shard, atomically)."""
    base = rollout.get_robot("simple_gears")
    robot = dataclasses.replace(base, model=mujoco.MjModel.from_xml_path(str(model_path)), level="simple_gears")
    space = registry.space("5d")
    cache.mkdir(parents=True, exist_ok=True)
    parts = []
    for start in tqdm(range(0, len(grid), shard), desc="corrected map", unit="shard"):
        path = cache / f"shard_{start:06d}.npz"
        if not path.exists():
            r = rollout.simulate(
                robot,
                "5d",
                space.from_unit(grid[start : start + shard]),
                duration_s=MAP_EPISODE_S,
                seeds=range(start, min(start + shard, len(grid))),
            )
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, dog=np.asarray(r.outcome.dog, float), cost=np.asarray(r.outcome.cost, float))
            tmp.replace(path)
        parts.append(np.load(path))
    return {"dog": np.concatenate([p["dog"] for p in parts]), "cost": np.concatenate([p["cost"] for p in parts])}


def bo(grid: np.ndarray, dog: np.ndarray, cost: np.ndarray, setting: Setting) -> pd.DataFrame:
    data = SettingData(
        grid=torch.tensor(grid, dtype=torch.float64),
        phi_sim=torch.tensor(np.maximum(dog, -10.0)[:, None], dtype=torch.float64),
        cost_sim=torch.tensor(cost, dtype=torch.float64),
        nruns=setting.runs,
    )
    cfg = engine.EngineConfig(
        method=setting.method,
        nruns=setting.runs,
        ntrials=setting.trials,
        ninit=setting.ninit,
        seed=setting.seed,
        acq_threads=2,
    )
    return engine.run_setting(cfg, data, hardware(setting, 2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--trials", type=int, default=15)
    ap.add_argument("--out", default="docs/results/diagnosis/close_loop")
    ap.add_argument("--corrected", default="docs/results/diagnosis/biped_gap/diagnosis/corrected_model.xml")
    args = ap.parse_args(argv)
    out = Path(args.out)
    shipped = shipped_map("5d", "simple_gears")
    # every cached result is keyed by what determines it: the corrected model's content (so a
    # re-diagnosed model never reuses another model's map) and the BO run's size
    model_key = hashlib.sha256(Path(args.corrected).read_bytes()).hexdigest()[:16]
    fmap = corrected_map(Path(args.corrected), shipped.grid, out / "map_shards" / model_key)
    sim_walk = {
        "simple_gears": float(np.mean(shipped.cost < WALK_COST_THRESHOLD)),
        "corrected": float(np.mean(fmap["cost"] < WALK_COST_THRESHOLD)),
    }
    hw = shipped_map("5d", "hardware")
    corr = {
        "simple_gears": float(np.corrcoef(shipped.dog, hw.dog)[0, 1]),
        "corrected": float(np.corrcoef(fmap["dog"], hw.dog)[0, 1]),
    }
    hw_walk = hw.cost < WALK_COST_THRESHOLD  # the share of grid points whose walk verdict agrees
    agree = {
        "simple_gears": float(np.mean((shipped.cost < WALK_COST_THRESHOLD) == hw_walk)),
        "corrected": float(np.mean((fmap["cost"] < WALK_COST_THRESHOLD) == hw_walk)),
    }
    summary = {
        "corrected_model_sha256_16": model_key,
        "runs": args.runs,
        "trials": args.trials,
        "map_walk_fraction": sim_walk,
        "dog_correlation_with_hardware_map": corr,
        "walk_agreement_with_hardware_map": agree,
        "mean_best_cost_at_last_trial": {},
        "walked_by_trial": {},
    }
    for name, dog, cost in (("simple_gears", shipped.dog, shipped.cost), ("corrected", fmap["dog"], fmap["cost"])):
        key = f"{model_key}_" if name == "corrected" else ""
        path = out / f"dog_{name}_{key}r{args.runs}_t{args.trials}.parquet"
        if path.exists():
            df = pd.read_parquet(path)
        else:
            setting = Setting(
                controller="5d",
                method="dog",
                simulator="simple_gears",
                perturbation=0.2,
                runs=args.runs,
                trials=args.trials,
            )
            df = bo(shipped.grid, dog, cost, setting)
            tmp = path.with_suffix(".tmp")
            df.to_parquet(tmp, index=False)
            tmp.replace(path)
        walked = df.groupby("trial")["walked_so_far"].mean() if "walked_so_far" in df else None
        if walked is None:
            first = df[df.walked].groupby("run").trial.min()
            walked = pd.Series({t: float((first <= t).sum()) / args.runs for t in sorted(df.trial.unique())})
        summary["walked_by_trial"][name] = {int(k): float(v) for k, v in walked.items()}
        summary["mean_best_cost_at_last_trial"][name] = float(df[df.trial == df.trial.max()].best_cost.mean())
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
