"""What a BO method is: how it picks each run's next trial and what it learns from a trial.

A method sees only tensors: the shared candidate grid (unit cube, ``N x d``), the simulated
tables on that grid (features, cost, behaviour descriptors), and each trial's hardware outcome.
Runs that share a setting advance in lockstep, so every model is one batched ``SingleTaskGP``
with ``batch_shape = R``.

Most methods only say which GP to build (:meth:`Method.model`); the default :meth:`Method.propose`
fits it (behind the reference's refit gate) and maximises discrete LogEI. A method with another
loop (IT&E: fixed hyperparameters, UCB, a stopping rule) overrides :meth:`Method.propose`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
import warnings
from typing import ClassVar

import numpy as np
import torch
from botorch.exceptions.warnings import InputDataWarning
from botorch.models import SingleTaskGP

from dogbo.bo import acquisition
from dogbo.gp import fit as gpfit

log = logging.getLogger("dogbo.bo")

REFIT_SPAN = 50.0  # the reference's gate: refit once the observed costs span more than 50

# outcome scaling shared by every method: y = (50 - cost) / 25, so a walker (cost < 50) has y > 0
COST_CENTER, COST_SCALE = 50.0, 25.0


def cost_to_y(cost: torch.Tensor) -> torch.Tensor:
    return (COST_CENTER - cost) / COST_SCALE


def y_to_cost(y: torch.Tensor) -> torch.Tensor:
    return COST_CENTER - COST_SCALE * y


@dataclasses.dataclass
class SettingData:
    """What the simulation precomputed for one setting, as tensors on the candidate grid.

    grid: ``N x d`` unit-cube candidates; phi_sim: ``N x m`` simulated features (DoG);
    cost_sim: ``N`` simulated cost (for the cost prior); nruns: R; descriptor: ``N x k``
    behaviour descriptors normalised to [0, 1] (IT&E, whose grid is its map's elites).
    """

    grid: torch.Tensor
    phi_sim: torch.Tensor | None
    cost_sim: torch.Tensor | None
    nruns: int
    descriptor: torch.Tensor | None = None


@dataclasses.dataclass
class TrialResult:
    """Hardware outcome of one trial of every run: cost ``R``, walked ``R``, phi_hw ``R x m``."""

    cost: torch.Tensor
    walked: torch.Tensor
    phi_hw: torch.Tensor | None = None


@dataclasses.dataclass(frozen=True)
class ProposeOptions:
    """Engine settings a proposal honours: the refit gate, acquisition chunk and threads."""

    refit_gate: bool = True
    chunk: int = acquisition.DEFAULT_CHUNK
    acq_threads: int | None = None
    #: start each fit from the previous fitted hyperparameters instead of the model's defaults
    warm_start: bool = False


@dataclasses.dataclass
class Proposal:
    """Next grid index of every run (``R`` long), whether hyperparameters were fitted, the runs
    that stop now (``R`` bool or None: a stopped run is never evaluated again), and the seconds
    spent building/fitting the model and maximising the acquisition."""

    index: torch.Tensor
    fitted: bool | np.ndarray = False  # per run (``R`` bool) or one value for all
    stop: torch.Tensor | None = None
    fit_s: float = 0.0
    acq_s: float = 0.0


def _restore_members(model, before: dict[str, torch.Tensor], members: torch.Tensor) -> None:
    """Set the hyperparameters of the batch ``members`` (``R`` bool) back to ``before``."""
    if not bool(members.any()):
        return
    R = members.shape[0]
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.dim() == 0 or p.shape[0] != R:
                raise ValueError(
                    f"hyperparameter {name!r} of shape {tuple(p.shape)} is not per run (leading "
                    f"dimension {R}): the per-run refit gate cannot hold it back"
                )
            p[members] = before[name][members]


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Temporarily use ``n`` torch threads (None: leave the setting)."""
    old = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def fit(model) -> bool:
    """Fit a GP's hyperparameters by marginal likelihood; False (values kept) if BoTorch gives up."""
    return gpfit.fit(model)


class Method:
    """Base class of BO methods; subclasses set ``name`` and override :meth:`model` (or :meth:`propose`)."""

    name: ClassVar[str] = ""
    #: the reference refits hyperparameters of feature-based methods only once the observed costs
    #: span more than 50 (a walker was seen); SE refits from the start
    uses_refit_gate: ClassVar[bool] = False
    needs_features: ClassVar[bool] = False
    needs_cost: ClassVar[bool] = False
    needs_descriptor: ClassVar[bool] = False
    #: the first ``ninit`` trials are random grid points (False: the method picks from trial 1)
    random_init: ClassVar[bool] = True

    def __init__(self, data: SettingData, **options):
        if self.needs_features and data.phi_sim is None:
            raise ValueError(f"method {self.name!r} needs a simulated feature map (phi_sim)")
        if self.needs_cost and data.cost_sim is None:
            raise ValueError(f"method {self.name!r} needs a simulated cost map (cost_sim)")
        if self.needs_descriptor and data.descriptor is None:
            raise ValueError(f"method {self.name!r} needs behaviour descriptors of its grid (a MAP-Elites map)")
        if options:
            raise ValueError(f"method {self.name!r} takes no options {sorted(options)}")
        self.data = data
        self._fitted: dict[str, torch.Tensor] | None = None  # hyperparameters of the last fit

    def model(self, X: torch.Tensor, Y: torch.Tensor) -> SingleTaskGP:
        """A batched GP on ``R x n x d`` inputs and ``R x n x 1`` scaled outcomes (not fitted)."""
        raise NotImplementedError

    def propose(
        self,
        X: torch.Tensor | None,
        Y: torch.Tensor | None,
        costs: torch.Tensor | None,
        available: torch.Tensor,
        options: ProposeOptions,
    ) -> Proposal:
        """Pick every run's next grid point.

        Args:
          X: ``R x n x d`` inputs so far, Y: ``R x n x 1`` scaled outcomes, costs: ``R x n``
            (all None before the first trial of a method without random initial trials).
          available: ``R x N`` bool, False where a run already evaluated the point.

        The default builds :meth:`model`, fits it unless the refit gate holds it back, and takes
        the argmax of discrete LogEI over the available points.
        """
        t0 = time.perf_counter()
        with warnings.catch_warnings():  # outcomes are scaled by a fixed affine map on purpose
            warnings.simplefilter("ignore", InputDataWarning)
            model = self.model(X, Y)
        R = X.shape[0]
        if options.refit_gate and self.uses_refit_gate:  # per run: its own costs must span > 50
            gate_open = (costs.max(-1).values - costs.min(-1).values) > REFIT_SPAN
        else:
            gate_open = torch.ones(R, dtype=torch.bool)
        fitted = torch.zeros(R, dtype=torch.bool)
        if bool(gate_open.any()):
            if options.warm_start:
                self.warm_start(model)
            before = {n: p.detach().clone() for n, p in model.named_parameters()}
            if fit(model):
                # the runs still behind their gate keep their hyperparameters (the batched fit
                # moved every member; members are independent, so the others are unaffected)
                _restore_members(model, before, ~gate_open)
                fitted = gate_open
                self._fitted = {n: p.detach().clone() for n, p in model.named_parameters()}
        model.eval()
        t1 = time.perf_counter()
        best = Y.squeeze(-1).max(-1).values
        with torch_threads(options.acq_threads):
            idx, _ = acquisition.maximize_discrete_log_ei(model, self.data.grid, available, best, chunk=options.chunk)
        return Proposal(index=idx, fitted=fitted.numpy(), fit_s=t1 - t0, acq_s=time.perf_counter() - t1)

    def warm_start(self, model) -> None:
        """Set ``model``'s hyperparameters to those of the last fit (same names and shapes only)."""
        if self._fitted is None:
            return
        with torch.no_grad():
            for name, p in model.named_parameters():
                prev = self._fitted.get(name)
                if prev is not None and prev.shape == p.shape:
                    p.copy_(prev)

    def observe(self, X: torch.Tensor, result: TrialResult) -> None:
        """Learn from the newest trial of every run (``X``: ``R x d``); default: nothing."""

    def trace(self) -> dict[str, torch.Tensor]:
        """Per-run quantities to record for the latest trial (e.g. the mismatch mean ḡ)."""
        return {}
