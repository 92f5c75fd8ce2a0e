"""The lockstep BO engine: all runs of one setting advance together, trial by trial.

Per trial: one batched GP (``batch_shape = R`` runs) is built by the method and, once allowed by
the refit gate, its hyperparameters are fitted with ``fit_gpytorch_mll``; discrete LogEI picks
one unevaluated grid point per run; the hardware callable evaluates all R picks in one call
(one batched simulation); the method learns from the outcomes. The engine knows nothing of
MuJoCo: ``evaluate`` is any callable from unit-cube points to :class:`TrialResult`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
import warnings
from typing import Callable

import numpy as np
import pandas as pd
import torch
from botorch.exceptions.warnings import InputDataWarning, OptimizationWarning
from botorch.exceptions.errors import ModelFittingError
from botorch.fit import fit_gpytorch_mll
from gpytorch.mlls import ExactMarginalLogLikelihood

from dogbo.bo import acquisition
from dogbo.bo import methods as method_registry
from dogbo.bo.methods.base import SettingData, TrialResult, cost_to_y

log = logging.getLogger(__name__)

WALK_COST = 50.0
REFIT_SPAN = 50.0  # the reference's gate: refit once the observed costs span more than 50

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

    def __post_init__(self):
        for name in ("nruns", "ntrials", "ninit"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1; got {getattr(self, name)}")
        if self.ninit > self.ntrials:
            raise ValueError(f"ninit ({self.ninit}) exceeds ntrials ({self.ntrials})")


def run_seeds(cfg: EngineConfig) -> np.ndarray:
    """Seed of each run (the reference seeds runs 1..50): also its hardware robot's draw."""
    return cfg.seed * 1000 + np.arange(1, cfg.nruns + 1)


def initial_points(cfg: EngineConfig, ngrid: int) -> np.ndarray:
    """``R x ninit`` distinct random grid indices, one generator per run seed."""
    if cfg.ninit > ngrid:
        raise ValueError(f"the grid has {ngrid} points, fewer than ninit = {cfg.ninit}")
    return np.stack([np.random.default_rng(s).choice(ngrid, cfg.ninit, replace=False) for s in run_seeds(cfg)])


@contextlib.contextmanager
def _threads(n: int | None):
    old = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _fit(model) -> bool:
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizationWarning)
        warnings.simplefilter("ignore", InputDataWarning)
        try:
            fit_gpytorch_mll(mll)
            return True
        except ModelFittingError as err:  # failed even after BoTorch's retries: keep the previous values
            log.warning("GP fit failed, keeping the previous hyperparameters: %s", err)
            return False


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
      evaluate: ``(X: R x d unit-cube points, run_seeds: R) -> TrialResult`` (the hardware).
      progress: called after each trial with (trial, summary dict).

    Returns:
      one row per (run, trial): run, seed, trial, grid index, x_0.., cost, best_cost, walked,
      walked_so_far, phi_sim_*, phi_hw_*, method traces (e.g. g_bar_*), fit/acq/eval seconds.
    """
    if data.grid.dtype != torch.float64:
        raise ValueError("the candidate grid must be float64 (BoTorch's numerics assume it)")
    if data.grid.ndim != 2 or data.grid.shape[0] == 0:
        raise ValueError(f"the candidate grid must be a non-empty N x d tensor; got {tuple(data.grid.shape)}")
    if data.nruns != cfg.nruns:
        raise ValueError(f"data is for {data.nruns} runs, config for {cfg.nruns}")
    torch.manual_seed(cfg.seed)
    method = method_registry.get(cfg.method)(data, **cfg.method_options)
    R, N = cfg.nruns, data.grid.shape[0]
    seeds = run_seeds(cfg)
    available = torch.ones(R, N, dtype=torch.bool)
    rows = torch.arange(R)
    X_hist, y_hist, cost_hist = [], [], []
    records = []
    init = initial_points(cfg, N)
    for trial in range(cfg.ntrials):
        t0 = time.perf_counter()
        fitted = False
        if trial < cfg.ninit:
            idx = torch.as_tensor(init[:, trial])
            t_fit = t_acq = 0.0
        else:
            X = torch.stack(X_hist, -2)  # R x n x d
            Y = torch.stack(y_hist, -1).unsqueeze(-1)  # R x n x 1
            with warnings.catch_warnings():  # outcomes are scaled by a fixed affine map on purpose
                warnings.simplefilter("ignore", InputDataWarning)
                model = method.model(X, Y)
            costs = torch.stack(cost_hist, -1)
            span = (costs.max(-1).values - costs.min(-1).values).max()
            if not (cfg.refit_gate and method.uses_refit_gate) or span > REFIT_SPAN:
                fitted = _fit(model)
            model.eval()
            t_fit = time.perf_counter() - t0
            best = Y.squeeze(-1).max(-1).values
            with _threads(cfg.acq_threads):
                idx, _ = acquisition.maximize_discrete_log_ei(model, data.grid, available, best, chunk=cfg.chunk)
            t_acq = time.perf_counter() - t0 - t_fit
        available[rows, idx] = False
        x_new = data.grid[idx]  # R x d
        t1 = time.perf_counter()
        result = evaluate(x_new, seeds)
        t_eval = time.perf_counter() - t1
        _check_result(result, R)
        method.observe(x_new, result)
        X_hist.append(x_new)
        y_hist.append(cost_to_y(result.cost.to(torch.float64)))
        cost_hist.append(result.cost.to(torch.float64))
        traces = method.trace()
        records.append(_rows(cfg, trial, seeds, idx, x_new, result, data, traces, fitted, t_fit, t_acq, t_eval))
        if progress is not None:
            best_cost = torch.stack(cost_hist, -1).min(-1).values
            progress(trial, {"walked": float((best_cost < WALK_COST).double().mean()),
                             "fit_s": t_fit, "acq_s": t_acq, "eval_s": t_eval})
    df = pd.concat(records, ignore_index=True)
    df["best_cost"] = df.groupby("run")["cost"].cummin()
    df["walked_so_far"] = df["best_cost"] < WALK_COST
    return df


def _check_result(result: TrialResult, R: int) -> None:
    if result.cost.shape != (R,):
        raise ValueError(f"evaluate must return R = {R} costs; got shape {tuple(result.cost.shape)}")
    if not torch.isfinite(result.cost).all():
        raise ValueError("evaluate returned a non-finite cost")


def _rows(cfg, trial, seeds, idx, x_new, result, data, traces, fitted, t_fit, t_acq, t_eval) -> pd.DataFrame:
    R = len(seeds)
    out = {
        "method": cfg.method, "run": np.arange(R), "seed": seeds, "trial": trial + 1,
        "grid_index": idx.numpy(), "cost": result.cost.double().numpy(),
        "walked": result.walked.numpy().astype(bool), "fitted": fitted,
        "fit_s": t_fit, "acq_s": t_acq, "eval_s": t_eval,
    }
    for j in range(x_new.shape[-1]):
        out[f"x_{j}"] = x_new[:, j].numpy()
    if data.phi_sim is not None:
        phi = data.phi_sim[idx]
        for j in range(phi.shape[-1]):
            out[f"phi_sim_{j}"] = phi[:, j].numpy()
    if result.phi_hw is not None:
        for j in range(result.phi_hw.shape[-1]):
            out[f"phi_hw_{j}"] = result.phi_hw[:, j].double().numpy()
    for name, value in traces.items():
        value = value.reshape(R, -1)
        for j in range(value.shape[-1]):
            out[f"{name}_{j}"] = value[:, j].detach().double().numpy()
    return pd.DataFrame(out)
