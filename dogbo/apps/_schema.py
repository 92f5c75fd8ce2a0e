"""Typed schemas of the Hydra apps' primary configs, registered in Hydra's ConfigStore.

Each primary YAML (``conf/run.yaml``, ``map.yaml``, ``elites.yaml``, ``sim.yaml``) names its
schema first in its defaults list (``- run_schema``), so the composed config is a structured
config: a value of the wrong type (``runs=abc``) or a key that does not exist fails at
composition, before any work, and :func:`dogbo.apps._conf.run_app` reports it in one line.
The YAML files hold the values and their comments; these dataclasses hold only the types
(``MISSING``: the value comes from the YAML or its config group).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.plugins import Plugins
from omegaconf import MISSING

from hydra_plugins.dogbo_grids import grids_sweeper


@dataclass
class ControllerConf:
    """``conf/controller/*.yaml``."""

    name: str = MISSING
    grid_size: int = MISSING


@dataclass
class SimulatorConf:
    """``conf/simulator/*.yaml``: the fidelity level a map is simulated on."""

    level: str = MISSING


@dataclass
class MethodConf:
    """``conf/method/*.yaml``: the method's name and its constructor options."""

    name: str = MISSING
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class MapSourceConf:
    source: str = MISSING
    grid_size: int = MISSING
    episode_s: float = MISSING
    cache_dir: str = MISSING


@dataclass
class ElitesSourceConf:
    source: str = MISSING
    evaluations: int = MISSING
    init: int = MISSING
    batch_size: int = MISSING
    episode_s: float = MISSING
    cache_dir: str = MISSING


@dataclass
class RunConf:
    """``dogbo-run``."""

    controller: ControllerConf = field(default_factory=ControllerConf)
    method: MethodConf = field(default_factory=MethodConf)
    simulator: SimulatorConf = field(default_factory=SimulatorConf)
    perturbation: float = MISSING
    runs: int = MISSING
    trials: int = MISSING
    ninit: int = MISSING
    seed: int = MISSING
    refit_gate: bool = MISSING
    warm_start: bool = MISSING
    first_run_seed: int | None = MISSING
    features: str = MISSING
    hardware_episode_s: float = MISSING
    nthread: int = MISSING
    torch_threads: int = MISSING
    map: MapSourceConf = field(default_factory=MapSourceConf)
    elites: ElitesSourceConf = field(default_factory=ElitesSourceConf)
    results_dir: str | None = MISSING


@dataclass
class MapConf:
    """``dogbo-map``."""

    controller: ControllerConf = field(default_factory=ControllerConf)
    simulator: SimulatorConf = field(default_factory=SimulatorConf)
    grid_size: int = MISSING
    episode_s: float = MISSING
    seed: int = MISSING
    shard_size: int = MISSING
    nthread: int = MISSING
    workers: int = MISSING
    cache_dir: str = MISSING
    export: str | None = MISSING
    progress: bool = MISSING


@dataclass
class DescriptorConf:
    ranges: dict[str, list[float]] = field(default_factory=dict)
    bins: dict[str, int] = field(default_factory=dict)


@dataclass
class ElitesConf:
    """``dogbo-elites``."""

    controller: ControllerConf = field(default_factory=ControllerConf)
    simulator: SimulatorConf = field(default_factory=SimulatorConf)
    evaluations: int = MISSING
    init: int = MISSING
    batch_size: int = MISSING
    episode_s: float = MISSING
    seed: int = MISSING
    iso_sigma: float = MISSING
    line_sigma: float = MISSING
    descriptor: DescriptorConf = field(default_factory=DescriptorConf)
    nthread: int = MISSING
    cache_dir: str = MISSING
    export: str | None = MISSING
    progress: bool = MISSING


@dataclass
class SimConf:
    """``dogbo-sim``."""

    controller: ControllerConf = field(default_factory=ControllerConf)
    level: str = MISSING
    params: list[float] | None = MISSING
    duration_s: float = MISSING
    perturbation: float = MISSING
    seed: int = MISSING
    nthread: int = MISSING
    render: bool = MISSING


#: schema name in the ConfigStore -> dataclass; ``conf/<app>.yaml`` lists ``<app>_schema`` first
SCHEMAS = {"run_schema": RunConf, "map_schema": MapConf, "elites_schema": ElitesConf, "sim_schema": SimConf}


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent: a second call replaces them)."""
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        cs.store(name=name, node=node)
    # hydra/sweeper=grids (the figures' sweeps): importing the plugin stored its config; its class
    # is added to Hydra's plugin table too, which Hydra's scan of the hydra_plugins namespace
    # cannot fill in an editable install (setuptools' import hook lists no modules)
    cls = grids_sweeper.GridsSweeper
    Plugins.instance().class_name_to_class.setdefault(f"{cls.__module__}.{cls.__name__}", cls)
