"""``dogbo-run``: BO on simulated hardware for one setting, or a Hydra sweep of settings (``-m``)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from dogbo import experiment
from dogbo.apps import _schema
from dogbo.apps._conf import config_dir, run_app
from dogbo.bo import methods
from dogbo.maps import elites
from dogbo.maps import features as maps

log = logging.getLogger("dogbo.run")


def load_feature_map(cfg: DictConfig) -> experiment.SimulationMap:
    """The setting's simulated map: the shipped one, or a cached/built one (``map.source``).

    For ``method=ite`` it is the behaviour (MAP-Elites) map of ``elites.source``.
    """
    controller, level = cfg.controller.name, cfg.simulator.level
    if cfg.method.name == "ite":
        return load_elites(cfg)
    if cfg.map.source == "shipped":
        return maps.shipped_map(controller, level)
    if cfg.map.source == "cache":
        spec = maps.MapSpec(
            controller=controller, level=level, grid_size=int(cfg.map.grid_size), episode_s=float(cfg.map.episode_s)
        )
        return maps.map_for(spec, Path(cfg.map.cache_dir).expanduser(), nthread=cfg.nthread)
    raise ValueError(f"unknown map.source {cfg.map.source!r}; allowed: shipped, cache")


def load_elites(cfg: DictConfig) -> elites.EliteMap:
    controller, level = cfg.controller.name, cfg.simulator.level
    if cfg.elites.source == "shipped":
        return elites.shipped_elites(controller, level)
    if cfg.elites.source == "cache":
        e = cfg.elites
        spec = elites.EliteSpec(
            controller=controller,
            level=level,
            evaluations=int(e.evaluations),
            init=int(e.init),
            batch_size=int(e.batch_size),
            episode_s=float(e.episode_s),
        )
        return elites.elites_for(spec, Path(cfg.elites.cache_dir).expanduser(), nthread=cfg.nthread)
    raise ValueError(f"unknown elites.source {cfg.elites.source!r}; allowed: shipped, cache")


def setting_of(cfg: DictConfig) -> experiment.Setting:
    raw = cfg.method.get("options")
    options = {} if raw is None else OmegaConf.to_container(raw, resolve=True)
    return experiment.Setting(
        controller=cfg.controller.name,
        method=cfg.method.name,
        simulator=cfg.simulator.level,
        perturbation=float(cfg.perturbation),
        runs=int(cfg.runs),
        trials=int(cfg.trials),
        ninit=int(cfg.ninit),
        seed=int(cfg.seed),
        refit_gate=bool(cfg.refit_gate),
        features=cfg.features,
        hardware_episode_s=float(cfg.hardware_episode_s),
        method_options=tuple(sorted(options.items())),
        warm_start=bool(cfg.warm_start),
        first_run_seed=None if cfg.first_run_seed is None else int(cfg.first_run_seed),
    ).check()


def results_dir(cfg: DictConfig) -> Path:
    """``results_dir``, or by default ``results/`` inside the sweep directory (``-m``: all
    settings of a sweep share it, so ``dogbo-report SWEEP_DIR`` finds them) or the run directory.

    Run the same sweep again with the same ``hydra.sweep.dir`` (or ``results_dir``) to reuse
    its finished settings and resume a killed one from its journal.
    """
    if cfg.results_dir is not None:
        return Path(cfg.results_dir)
    hc = HydraConfig.get()
    return Path(hc.sweep.dir if hc.mode == RunMode.MULTIRUN else hc.runtime.output_dir) / "results"


def run(cfg: DictConfig) -> Path:
    # small GP linear algebra is far slower with several OpenMP threads on a busy machine
    torch.set_num_threads(int(cfg.torch_threads))
    setting = setting_of(cfg)
    methods.get(setting.method)  # unknown / not yet implemented methods fail before any work
    feature_map = load_feature_map(cfg)
    where = results_dir(cfg)
    reused = experiment.finished_table(setting, feature_map, where) is not None
    bar = (
        None
        if reused
        else tqdm(total=setting.trials, desc=f"{setting.method} p={setting.perturbation:g}", unit="trial")
    )

    def progress(trial: int, info: dict) -> None:
        bar.update(1)
        bar.set_postfix(walked=f"{info['walked']:.0%}", fit=f"{info['fit_s']:.1f}s", sim=f"{info['eval_s']:.1f}s")

    path, df = experiment.run(setting, feature_map, where, nthread=cfg.nthread, progress=progress)
    if bar is not None:
        bar.close()
    final = df[df.trial == df.trial.max()]
    summary = {
        "results": str(path.resolve()),
        "setting": setting.key(),
        "reused": reused,
        "walked_fraction_final": float(final.walked_so_far.mean()),
        "mean_best_cost_final": float(final.best_cost.mean()),
    }
    out = Path(HydraConfig.get().runtime.output_dir)
    (out / "result.json").write_text(json.dumps(summary, indent=2))
    log.info("%s%s: %s", setting, " (reused)" if reused else "", summary)
    return path


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="run")
def hydra_main(cfg: DictConfig) -> None:
    run(cfg)


def main() -> None:
    """``dogbo-run``; a bad override or config value is one line on stderr (exit status 2)."""
    run_app("dogbo-run", hydra_main, _schema.RunConf)


if __name__ == "__main__":
    main()
