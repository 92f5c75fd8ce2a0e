"""The lockstep BO engine: all runs of one setting advance together, trial by trial.

Per trial: the method proposes one unevaluated grid point per run (by default: one batched GP,
``batch_shape = R`` runs, fitted with ``fit_gpytorch_mll`` once the refit gate allows, and
discrete LogEI); the hardware callable evaluates all R picks in one call (one batched
simulation); the method learns from the outcomes. A method may stop runs (IT&E's stopping rule):
they are not evaluated again. The engine knows nothing of
MuJoCo: ``evaluate`` is any callable from unit-cube points to :class:`TrialResult`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable

import numpy as np
import pandas as pd
import torch

from dogbo.bo import acquisition
from dogbo.bo import methods as method_registry
from dogbo.bo.methods.base import REFIT_SPAN, ProposeOptions, SettingData, TrialResult, cost_to_y

__all__ = ["EngineConfig", "ProposeOptions", "run_setting", "run_seeds", "initial_points", "REFIT_SPAN", "WALK_COST"]

log = logging.getLogger(__name__)

WALK_COST = 50.0

Evaluate = Callable[[torch.Tensor, np.ndarray], TrialResult]


@dataclasses.dataclass
class EngineConfig:
    """How a setting is optimised (SPEC §6 defaults)."""

    method: str
    nruns: int = 50
    ntrials: int = 50
    ninit: int = 2
    seed: int = 0
    refit_gate: bool = True
    method_options: dict = dataclasses.field(default_factory=dict)
    chunk: int = acquisition.DEFAULT_CHUNK
    #: torch threads for the acquisition's large tensor work (None: leave torch's setting); the
    #: fits' small linear algebra runs faster on one thread when the machine is busy
    acq_threads: int | None = None
    #: each fit starts from the previous trial's fitted hyperparameters (False: from the defaults)
    warm_start: bool = False
    #: seed of the first run, the others following it (None: ``1000·seed + 1``, so seed 0 gives
    #: the reference's runs 1..50 and other seeds draws that never overlap)
    first_run_seed: int | None = None

    def __post_init__(self):
        for name in ("nruns", "ntrials", "ninit"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1; got {getattr(self, name)}")
        if self.ninit > self.ntrials:
            raise ValueError(f"ninit ({self.ninit}) exceeds ntrials ({self.ntrials})")
        if self.first_run_seed is not None and self.first_run_seed < 0:
            raise ValueError(f"first_run_seed must be >= 0 or None; got {self.first_run_seed}")


def run_seeds(cfg: EngineConfig) -> np.ndarray:
    """Seed of each run (the reference seeds runs 1..50): also its hardware robot's draw."""
    first = cfg.seed * 1000 + 1 if cfg.first_run_seed is None else cfg.first_run_seed
    return first + np.arange(cfg.nruns)


def initial_points(cfg: EngineConfig, ngrid: int) -> np.ndarray:
    """``R x ninit`` distinct random grid indices, one generator per run seed."""
    if cfg.ninit > ngrid:
        raise ValueError(f"the grid has {ngrid} points, fewer than ninit = {cfg.ninit}")
    return np.stack([np.random.default_rng(s).choice(ngrid, cfg.ninit, replace=False) for s in run_seeds(cfg)])


def run_setting(
    cfg: EngineConfig,
    data: SettingData,
    evaluate: Evaluate,
    progress: Callable[[int, dict], None] | None = None,
) -> pd.DataFrame:
    """Run ``cfg.nruns`` BO runs of ``cfg.ntrials`` trials in lockstep; return the tidy trace.

    Args:
      cfg: method name, runs, trials, seeds.
      data: candidate grid (unit cube, float64) and the simulated tables on it.
      evaluate: ``(X: R' x d unit-cube points, run_seeds: R') -> TrialResult`` (the hardware); it
        gets the runs still going (all of them unless the method has a stopping rule).
      progress: called after each trial with (trial, summary dict).

    Returns:
      one row per (run, trial): run, seed, trial, grid index, x_0.., cost, best_cost, walked,
      walked_so_far, stopped, phi_sim_*, phi_hw_*, method traces (e.g. g_bar_*), fit/acq/eval
      seconds. Rows of a run after it stopped have ``stopped`` True, no grid index (−1), NaN
      cost and x, and carry its best cost forward.
    """
    if data.grid.dtype != torch.float64:
        raise ValueError("the candidate grid must be float64 (BoTorch's numerics assume it)")
    if data.grid.ndim != 2 or data.grid.shape[0] == 0:
        raise ValueError(f"the candidate grid must be a non-empty N x d tensor; got {tuple(data.grid.shape)}")
    if data.nruns != cfg.nruns:
        raise ValueError(f"data is for {data.nruns} runs, config for {cfg.nruns}")
    torch.manual_seed(cfg.seed)
    method = method_registry.create(cfg.method, data, cfg.method_options)
    R, N = cfg.nruns, data.grid.shape[0]
    if cfg.ntrials > N:
        raise ValueError(f"{cfg.ntrials} trials need as many grid points; the grid has {N}")
    seeds = run_seeds(cfg)
    ninit = cfg.ninit if method.random_init else 0
    options = ProposeOptions(
        refit_gate=cfg.refit_gate, chunk=cfg.chunk, acq_threads=cfg.acq_threads, warm_start=cfg.warm_start
    )
    available = torch.ones(R, N, dtype=torch.bool)
    active = torch.ones(R, dtype=torch.bool)
    rows = torch.arange(R)
    X_hist, y_hist, cost_hist = [], [], []
    records = []
    init = initial_points(cfg, N) if ninit else None
    last: TrialResult | None = None
    idx_last: torch.Tensor | None = None
    for trial in range(cfg.ntrials):
        fitted, t_fit, t_acq = False, 0.0, 0.0
        if trial < ninit:
            idx = torch.as_tensor(init[:, trial])
        else:
            X = torch.stack(X_hist, -2) if X_hist else None  # R x n x d
            Y = torch.stack(y_hist, -1).unsqueeze(-1) if y_hist else None  # R x n x 1
            costs = torch.stack(cost_hist, -1) if cost_hist else None
            prop = method.propose(X, Y, costs, available, options)
            idx, fitted, t_fit, t_acq = prop.index, prop.fitted, prop.fit_s, prop.acq_s
            if prop.stop is not None:
                active &= ~prop.stop
        if not active.any():
            records.append(_stopped_rows(cfg, trial, seeds, data, active))
            continue
        if last is not None:  # a stopped run keeps its last point in the history (never used again)
            idx = torch.where(active, idx, idx_last)
        available[rows[active], idx[active]] = False
        x_new = data.grid[idx]  # R x d
        t1 = time.perf_counter()
        part = evaluate(x_new[active], seeds[active.numpy()])
        t_eval = time.perf_counter() - t1
        _check_result(part, int(active.sum()))
        result = _scatter(part, active, last)
        method.observe(x_new, result)
        last, idx_last = result, idx
        X_hist.append(x_new)
        y_hist.append(cost_to_y(result.cost.to(torch.float64)))
        cost_hist.append(result.cost.to(torch.float64))
        traces = method.trace()
        records.append(_rows(cfg, trial, seeds, idx, x_new, result, data, traces, fitted, t_fit, t_acq, t_eval, active))
        if progress is not None:
            best_cost = torch.stack(cost_hist, -1).min(-1).values
            progress(
                trial,
                {
                    "walked": float((best_cost < WALK_COST).double().mean()),
                    "fit_s": t_fit,
                    "acq_s": t_acq,
                    "eval_s": t_eval,
                    "active": int(active.sum()),
                },
            )
    df = pd.concat(records, ignore_index=True)
    df["best_cost"] = df.groupby("run")["cost"].cummin()
    df["best_cost"] = df.groupby("run")["best_cost"].ffill()
    df["walked_so_far"] = df["best_cost"] < WALK_COST
    return df


def _scatter(part: TrialResult, active: torch.Tensor, last: TrialResult | None) -> TrialResult:
    """The outcome of the active runs as an ``R``-row result; stopped runs repeat their last one."""
    if bool(active.all()):
        return part

    def fill(new, old):
        if new is None:
            return None
        out = old.clone().to(new.dtype)
        out[active] = new
        return out

    return TrialResult(
        cost=fill(part.cost, last.cost), walked=fill(part.walked, last.walked), phi_hw=fill(part.phi_hw, last.phi_hw)
    )


def _check_result(result: TrialResult, R: int) -> None:
    if result.cost.shape != (R,):
        raise ValueError(f"evaluate must return R = {R} costs; got shape {tuple(result.cost.shape)}")
    if not torch.isfinite(result.cost).all():
        raise ValueError("evaluate returned a non-finite cost")


def _rows(cfg, trial, seeds, idx, x_new, result, data, traces, fitted, t_fit, t_acq, t_eval, active) -> pd.DataFrame:
    R = len(seeds)
    gone = ~active.numpy()

    def col(value: torch.Tensor) -> np.ndarray:
        v = value.detach().double().numpy().copy()
        v[gone] = np.nan
        return v

    out = {
        "method": cfg.method,
        "run": np.arange(R),
        "seed": seeds,
        "trial": trial + 1,
        "grid_index": np.where(gone, -1, idx.numpy()),
        "cost": col(result.cost),
        "walked": result.walked.numpy().astype(bool) & ~gone,
        "stopped": gone,
        "fitted": fitted,
        "fit_s": t_fit,
        "acq_s": t_acq,
        "eval_s": t_eval,
    }
    for j in range(x_new.shape[-1]):
        out[f"x_{j}"] = col(x_new[:, j])
    if data.phi_sim is not None:
        phi = data.phi_sim[idx]
        for j in range(phi.shape[-1]):
            out[f"phi_sim_{j}"] = col(phi[:, j])
    if result.phi_hw is not None:
        for j in range(result.phi_hw.shape[-1]):
            out[f"phi_hw_{j}"] = col(result.phi_hw[:, j])
    for name, value in traces.items():
        value = value.reshape(R, -1)
        for j in range(value.shape[-1]):
            out[f"{name}_{j}"] = col(value[:, j])
    return pd.DataFrame(out)


def _stopped_rows(cfg, trial, seeds, data, active) -> pd.DataFrame:
    """Rows of a trial at which every run has stopped."""
    R = len(seeds)
    nan = np.full(R, np.nan)
    out = {
        "method": cfg.method,
        "run": np.arange(R),
        "seed": seeds,
        "trial": trial + 1,
        "grid_index": np.full(R, -1),
        "cost": nan,
        "walked": np.zeros(R, bool),
        "stopped": np.ones(R, bool),
        "fitted": False,
        "fit_s": 0.0,
        "acq_s": 0.0,
        "eval_s": 0.0,
    }
    for j in range(data.grid.shape[-1]):
        out[f"x_{j}"] = nan
    return pd.DataFrame(out)
