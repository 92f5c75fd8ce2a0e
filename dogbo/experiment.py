"""Wiring of one experimental setting: feature map + hardware simulation + BO engine.

A *setting* is (controller, method, simulator level of the map, perturbation, runs, trials,
seed, ...). Its results are one tidy Parquet file named by a hash of the setting, so a sweep that
is killed and restarted skips every finished setting and loses none; a setting killed midway
resumes from its trial journal (:mod:`dogbo.results.journal`) without simulating its finished trials again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from dogbo.bo import engine
from dogbo.bo import methods as registry_methods
from dogbo.bo.methods.base import SettingData, TrialResult
from dogbo.maps import elites
from dogbo.maps import features as maps
from dogbo.results.journal import TrialJournal
from dogbo.sim import perturb, rollout
from dogbo.sim.controllers import registry
from dogbo.sim.gait import WALK_COST_THRESHOLD
from dogbo.sim.robot import check_level

log = logging.getLogger("dogbo.experiment")

#: fields added after results were first written, with their defaults: a setting at the default
#: keeps the key (and the results file) it had before the field existed
_ADDED_FIELDS = {"warm_start": False, "first_run_seed": None}
#: method options added after results were first written, with their defaults (the same rule)
_ADDED_METHOD_OPTIONS = {"mismatch_mean": "constant", "mismatch_space": "x"}


def method_label(method: str, options: dict) -> str:
    """``method``, or ``method[k=v,...]`` with the options that differ from the method's own
    defaults: what tells two variants of one method apart in a report."""
    params = inspect.signature(registry_methods.get(method).__init__).parameters
    diff = {
        k: v
        for k, v in sorted(options.items())
        if k not in params or params[k].default is inspect.Parameter.empty or params[k].default != v
    }
    return method + ("[" + ",".join(f"{k}={v}" for k, v in diff.items()) + "]" if diff else "")


@dataclasses.dataclass(frozen=True)
class Setting:
    """Everything that determines one setting's results."""

    controller: str = "5d"
    method: str = "adjusted_dog"
    simulator: str = "hardware"  # level the feature map was simulated on
    perturbation: float = 0.0  # of the hardware robots
    runs: int = 50
    trials: int = 50
    ninit: int = 2
    seed: int = 0
    refit_gate: bool = True
    features: str = "dog"  # "dog" (scalar) or "dog4" (4-vector)
    hardware_episode_s: float = rollout.HARDWARE_EPISODE_S
    method_options: tuple = ()
    warm_start: bool = False  # fits start from the previous trial's hyperparameters
    first_run_seed: int | None = None  # runs seeded first_run_seed, +1, ... (None: 1000·seed + 1, ...)

    def key(self) -> str:
        fields = dataclasses.asdict(self)
        for name, default in _ADDED_FIELDS.items():  # added later: absent from older keys when at default
            if fields[name] == default:
                del fields[name]
        fields["method_options"] = [
            (name, value) for name, value in self.method_options if _ADDED_METHOD_OPTIONS.get(name, object()) != value
        ]
        text = json.dumps(fields, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def check(self) -> Setting:
        registry.space(self.controller)
        check_level(self.simulator)
        if self.features not in ("dog", "dog4"):
            raise ValueError(f"unknown features {self.features!r}; allowed: dog, dog4")
        perturb.check_perturbation(self.perturbation)
        for name in ("runs", "trials", "ninit"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer; got {getattr(self, name)}")
        if self.ninit > self.trials:
            raise ValueError(f"ninit ({self.ninit}) exceeds trials ({self.trials})")
        if self.first_run_seed is not None and self.first_run_seed < 0:
            raise ValueError(f"first_run_seed must be >= 0 or null; got {self.first_run_seed}")
        if not self.hardware_episode_s > 0:
            raise ValueError(f"hardware_episode_s must be positive; got {self.hardware_episode_s}")
        return self


SimulationMap = maps.FeatureMapData | elites.EliteMap


def setting_data(setting: Setting, feature_map: SimulationMap) -> SettingData:
    """Candidate grid and simulated tables of a setting, as float64 tensors.

    A feature map gives its Sobol grid, DoG and cost; a behaviour (MAP-Elites) map, for ``ite``,
    gives its elites as the grid, their simulated cost and their normalised descriptors.
    """
    if feature_map.level != setting.simulator:
        raise ValueError(f"the map was simulated on {feature_map.level!r}, the setting asks for {setting.simulator!r}")
    if isinstance(feature_map, elites.EliteMap):
        feature_map.check_for(setting.controller)
        return SettingData(
            grid=torch.tensor(feature_map.grid, dtype=torch.float64),
            phi_sim=None,
            cost_sim=torch.tensor(feature_map.cost, dtype=torch.float64),
            nruns=setting.runs,
            descriptor=torch.tensor(feature_map.normalised_descriptor(), dtype=torch.float64),
        )
    if setting.method == "ite":
        raise ValueError(
            "method 'ite' needs a behaviour (MAP-Elites) map, not a feature map: build one with dogbo-elites"
        )
    feature_map.check_for(setting.controller)
    grid = torch.tensor(feature_map.grid, dtype=torch.float64)  # a copy: map arrays may be read-only
    phi = feature_map.dog[:, None] if setting.features == "dog" else feature_map.dog4
    phi = torch.tensor(np.maximum(phi, -10.0), dtype=torch.float64)  # the reference clips at -10
    cost = torch.tensor(feature_map.cost, dtype=torch.float64)
    return SettingData(grid=grid, phi_sim=phi, cost_sim=cost, nruns=setting.runs)


def platform_tag() -> str:
    """What a table's hardware outcomes depend on beyond the setting: CPU, numpy, MuJoCo.

    A 30 s trial on a perturbed robot is chaotic: rounding that differs between CPUs or
    library builds can turn a fall into a walk, so traces are identical only on the same kind
    of machine and library versions; this string records which.
    """
    import platform

    import mujoco

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{cpu}; {platform.system()} {platform.machine()}; numpy {np.__version__}; mujoco {mujoco.__version__}"


def hardware(setting: Setting, nthread: int = 2) -> engine.Evaluate:
    """The "real robot": each run's own perturbed ``hardware`` robot, 30 s trials, batched."""
    space = registry.space(setting.controller)

    def evaluate(X: torch.Tensor, seeds: np.ndarray) -> TrialResult:
        x = space.from_unit(X.detach().numpy().clip(0.0, 1.0))
        r = rollout.simulate(
            "hardware",
            setting.controller,
            x,
            duration_s=setting.hardware_episode_s,
            perturbation=setting.perturbation,
            seeds=seeds,
            nthread=nthread,
        )
        o = r.outcome
        phi = o.dog[:, None] if setting.features == "dog" else o.dog4
        return TrialResult(
            cost=torch.as_tensor(o.cost, dtype=torch.float64),
            walked=torch.as_tensor(o.cost < WALK_COST_THRESHOLD),
            phi_hw=torch.as_tensor(phi, dtype=torch.float64),
        )

    return evaluate


def table_path(setting: Setting, results_dir: Path) -> Path:
    """Where a setting's table lives in ``results_dir`` (its journal beside it, ``.journal.pt``)."""
    name = f"{setting.method}-{setting.controller}-{setting.simulator}-p{setting.perturbation:g}-{setting.key()}"
    return Path(results_dir) / f"{name}.parquet"


def finished_table(setting: Setting, feature_map: SimulationMap, results_dir: Path) -> pd.DataFrame | None:
    """The setting's table if it was finished before on this map (to be reused), else None.

    A table made on another map (its ``map_key`` differs: the simulator, its model or the grid
    changed since) is not reused: :func:`run` runs the setting again and replaces it.
    """
    path = table_path(setting, results_dir)
    if not path.exists():
        return None
    done = pd.read_parquet(path)
    return done if _map_key_of(done) == feature_map.meta.get("key", "") else None


def _map_key_of(table: pd.DataFrame) -> str:
    return str(table["map_key"].iloc[0]) if "map_key" in table.columns and len(table) else ""


def run(
    setting: Setting,
    feature_map: SimulationMap,
    results_dir: Path,
    nthread: int = 2,
    progress: Callable[[int, dict], None] | None = None,
) -> tuple[Path, pd.DataFrame]:
    """Run a setting (or reuse its table if it was finished before); return the Parquet path and
    the table. A reused table is logged as such; a setting killed midway resumes from its journal."""
    setting.check()
    results_dir = Path(results_dir)
    path = table_path(setting, results_dir)
    map_key = feature_map.meta.get("key", "")
    done = finished_table(setting, feature_map, results_dir)
    if done is not None:
        log.info("%s: reused (finished earlier; delete the table to run the setting again)", path)
        return path, done
    if path.exists():  # made on another map (the simulator, its model or the grid changed since)
        log.warning(
            "%s was computed on feature map %s, not on the current map %s: running the setting again",
            path.name,
            _map_key_of(pd.read_parquet(path)) or "(unknown)",
            map_key,
        )
    data = setting_data(setting, feature_map)
    cfg = engine.EngineConfig(
        method=setting.method,
        nruns=setting.runs,
        ntrials=setting.trials,
        ninit=setting.ninit,
        seed=setting.seed,
        refit_gate=setting.refit_gate,
        method_options=dict(setting.method_options),
        acq_threads=nthread,
        warm_start=setting.warm_start,
        first_run_seed=setting.first_run_seed,
    )
    journal = TrialJournal(path.with_name(path.stem + ".journal.pt"), key=f"{setting.key()}:{map_key}")
    if len(journal):
        log.info("%s: resuming, %d trials journalled", path.name, len(journal))
    df = engine.run_setting(cfg, data, journal.wrap(hardware(setting, nthread)), progress=progress)
    for field in dataclasses.fields(setting):
        if field.name not in ("method", "method_options"):
            # the engine's ``seed`` column is each run's seed (its robot's draw); the setting's
            # seed, from which those derive, goes beside it
            df["setting_seed" if field.name == "seed" else field.name] = getattr(setting, field.name)
    df["platform"] = platform_tag()
    df["method_options"] = json.dumps(dict(setting.method_options), sort_keys=True, default=str)
    df["variant"] = method_label(setting.method, dict(setting.method_options))
    df["setting_key"] = setting.key()
    df["map_key"] = map_key
    df["wall_s"] = journal.spent_s()  # across restarts: a resumed setting's whole cost
    results_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    df.to_parquet(tmp, index=False)
    tmp.replace(path)
    journal.discard()
    return path, df
