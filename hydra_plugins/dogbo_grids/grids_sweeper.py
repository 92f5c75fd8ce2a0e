"""``hydra/sweeper=grids``: a sweep that is the union of several Cartesian grids.

Hydra's basic sweeper runs one Cartesian product. A paper figure is rarely one: Figure 2 runs
the 5-D and 9-D controllers at ±20/40/60 % for 20 trials, the 50-D one at ±20/40/50 % for 30,
and plain DoG alone at 0 %. ``grids`` lists such products; each is a mapping of override keys
to Hydra sweep values (``se,dog``, ``range(3)``, a single value), and the sweep runs every job
of every grid once, in order (a job two grids share runs once).

Overrides given on the command line apply to every grid and replace a grid's value of the same
key, so ``dogbo-run -m +experiment=figure2 method=se runs=5`` runs only ``se``, five runs per
setting, on every cell of the figure. Jobs are launched by the configured launcher (basic,
joblib, submitit) in batches of ``max_batch_size``; ``+hydra.sweeper.where.KEY=VALUE`` keeps the jobs
whose KEY is VALUE (``+hydra.sweeper.where.controller=5d``: the 5-D panels only);
``hydra.sweeper.dry_run=true`` lists the jobs and launches none.

Example (in an experiment config)::

    defaults:
      - override /hydra/sweeper: grids
    hydra:
      sweeper:
        grids:
          - {controller: "5d,9d", perturbation: "0.2,0.4,0.6", method: "se,dog", trials: 20}
          - {controller: 5d, perturbation: 0.0, method: dog, trials: 20}
"""

import itertools
import logging
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional  # no PEP 604 in the structured config: Hydra loads this module unregistered

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from hydra.core.plugins import Plugins
from hydra.errors import HydraException
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, ListConfig, OmegaConf

log = logging.getLogger(__name__)


@dataclass
class GridsSweeperConf:
    _target_: str = "hydra_plugins.dogbo_grids.grids_sweeper.GridsSweeper"
    max_batch_size: Optional[int] = None  # noqa: UP045
    # each grid: {override key: sweep value}; the sweep is the union of their products
    grids: list[Any] = field(default_factory=list)
    # keep only the jobs whose override of each key is one of the listed values,
    # e.g. +hydra.sweeper.where.controller=5d or +hydra.sweeper.where.method=[se,dog]
    where: dict[str, Any] = field(default_factory=dict)
    # list the jobs (one line of overrides each) and launch none
    dry_run: bool = False


ConfigStore.instance().store(group="hydra/sweeper", name="grids", node=GridsSweeperConf, provider="dogbo")


def _value_string(value: Any) -> str:
    """A grid value as override text: lists become Hydra's comma sweep, other values their text."""
    if isinstance(value, list | tuple | ListConfig):
        return ",".join(_value_string(v) for v in value)
    if isinstance(value, bool):
        return str(value).lower()
    return "null" if value is None else str(value)


def grid_jobs(parser: OverridesParser, grids: Sequence[dict], arguments: Sequence[str]) -> list[list[str]]:
    """The override lists of every job of the union of ``grids``, command-line ``arguments``
    applied to each (replacing a grid's value of the same key); duplicates dropped, order kept."""
    if not grids:
        raise HydraException("hydra.sweeper.grids is empty: list at least one grid of override key -> values")
    jobs: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()
    for n, grid in enumerate(grids):
        if not isinstance(grid, dict | DictConfig) or not grid:
            raise HydraException(f"hydra.sweeper.grids[{n}] must be a non-empty mapping of override keys to values")
        texts = [f"{k}={_value_string(v)}" for k, v in grid.items()] + list(arguments)
        merged: OrderedDict[str, Override] = OrderedDict()
        for o in parser.parse_overrides(texts):
            merged[o.key_or_group] = o  # later (the command line) wins
        axes = []
        for o in merged.values():
            key = o.get_key_element()
            if o.is_sweep_override():
                if not o.is_discrete_sweep():
                    raise HydraException(f"the grids sweeper takes lists and ranges; {key} is a {o.value_type.name}")
                axes.append([f"{key}={v}" for v in o.sweep_string_iterator()])
            else:
                axes.append([f"{key}={o.get_value_element_as_str()}"])
        for job in itertools.product(*axes):
            if job not in seen:
                seen.add(job)
                jobs.append(list(job))
    return jobs


def _same_value(text: str) -> str:
    """An override value for comparison: numbers by value (``0`` is ``0.0``), booleans in any
    case (``False`` is ``false``), the rest as text."""
    if text.lower() in ("true", "false"):
        return text.lower()
    try:
        return repr(float(text))
    except ValueError:
        return text


def _flatten(where: dict, prefix: str = "") -> dict:
    """``{"method": {"options": {"scale": 10}}}`` (Hydra's nesting of a dotted ``where`` key) as
    ``{"method.options.scale": 10}``."""
    out = {}
    for k, v in where.items():
        if isinstance(v, dict | DictConfig):
            out.update(_flatten(dict(v), f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def select_jobs(jobs: list[list[str]], where: dict) -> list[list[str]]:
    """The jobs whose override of every key of ``where`` is one of its values (a value or a list);
    a key no job sets is an error, so a typo does not silently select nothing."""
    if not where:
        return jobs
    where = _flatten(where)
    allowed = {
        k: {_same_value(_value_string(x)) for x in (v if isinstance(v, list | tuple | ListConfig) else [v])}
        for k, v in where.items()
    }
    keys = {o.split("=", 1)[0] for job in jobs for o in job}
    unknown = sorted(set(allowed) - keys)
    if unknown:
        raise HydraException(f"hydra.sweeper.where: no job sets {unknown}; the grids set {sorted(keys)}")

    def keep(job: list[str]) -> bool:
        values = dict(o.split("=", 1) for o in job)
        return all(k in values and _same_value(values[k]) in ok for k, ok in allowed.items())

    kept = [job for job in jobs if keep(job)]
    if not kept:
        raise HydraException(f"hydra.sweeper.where {where} matches none of the {len(jobs)} jobs")
    return kept


class GridsSweeper(Sweeper):
    """Runs the union of ``grids`` (see the module docstring) through the configured launcher."""

    def __init__(
        self,
        max_batch_size: int | None = None,
        grids: Sequence[dict] | None = None,
        where: dict | None = None,
        dry_run: bool = False,
    ) -> None:
        super().__init__()
        if max_batch_size is not None and max_batch_size < 1:
            raise HydraException(f"hydra.sweeper.max_batch_size must be >= 1 or null; got {max_batch_size}")
        self.max_batch_size = max_batch_size
        self.dry_run = bool(dry_run)
        self.where = {} if where is None else dict(where)
        self.grids = (
            [] if grids is None else [OmegaConf.to_container(g) if isinstance(g, DictConfig) else g for g in grids]
        )
        self.config: DictConfig | None = None
        self.launcher = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.hydra_context = hydra_context
        self.config = config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def sweep(self, arguments: list[str]) -> Any:
        assert self.config is not None and self.launcher is not None and self.hydra_context is not None
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        jobs = select_jobs(grid_jobs(parser, self.grids, arguments), self.where)
        if self.dry_run:
            for n, job in enumerate(jobs):
                print(f"#{n} " + " ".join(job))
            print(f"{len(jobs)} jobs from {len(self.grids)} grids (dry run: none launched)")
            return []
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        size = self.max_batch_size or len(jobs)
        log.info("grids sweeper: %d jobs from %d grids, in batches of %d", len(jobs), len(self.grids), size)
        returns = []
        for start in range(0, len(jobs), size):
            batch = jobs[start : start + size]
            self.validate_batch_is_legal(batch)
            results = self.launcher.launch(batch, initial_job_idx=start)
            for r in results:
                _ = r.return_value  # a failed job raises here, as with Hydra's basic sweeper
            returns.append(results)
        return returns
