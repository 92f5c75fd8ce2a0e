"""What a BO method is: how it builds the (batched) GP of a trial and what it learns from a trial.

A method sees only tensors: the shared candidate grid (unit cube, ``N x d``), the simulated
feature and cost tables on that grid, and each trial's hardware outcome. Runs that share a setting
advance in lockstep, so every model is one batched ``SingleTaskGP`` with ``batch_shape = R``.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import torch
from botorch.models import SingleTaskGP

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
    cost_sim: ``N`` simulated cost (for the cost prior); nruns: R.
    """

    grid: torch.Tensor
    phi_sim: torch.Tensor | None
    cost_sim: torch.Tensor | None
    nruns: int


@dataclasses.dataclass
class TrialResult:
    """Hardware outcome of one trial of every run: cost ``R``, walked ``R``, phi_hw ``R x m``."""

    cost: torch.Tensor
    walked: torch.Tensor
    phi_hw: torch.Tensor | None = None


class Method:
    """Base class of BO methods; subclasses set ``name`` and override :meth:`model`."""

    name: ClassVar[str] = ""
    #: the reference refits hyperparameters of feature-based methods only once the observed costs
    #: span more than 50 (a walker was seen); SE refits from the start
    uses_refit_gate: ClassVar[bool] = False
    needs_features: ClassVar[bool] = False
    needs_cost: ClassVar[bool] = False

    def __init__(self, data: SettingData, **options):
        if self.needs_features and data.phi_sim is None:
            raise ValueError(f"method {self.name!r} needs a simulated feature map (phi_sim)")
        if self.needs_cost and data.cost_sim is None:
            raise ValueError(f"method {self.name!r} needs a simulated cost map (cost_sim)")
        if options:
            raise ValueError(f"method {self.name!r} takes no options {sorted(options)}")
        self.data = data

    def model(self, X: torch.Tensor, Y: torch.Tensor) -> SingleTaskGP:
        """A batched GP on ``R x n x d`` inputs and ``R x n x 1`` scaled outcomes (not fitted)."""
        raise NotImplementedError

    def observe(self, X: torch.Tensor, result: TrialResult) -> None:
        """Learn from the newest trial of every run (``X``: ``R x d``); default: nothing."""

    def trace(self) -> dict[str, torch.Tensor]:
        """Per-run quantities to record for the latest trial (e.g. the mismatch mean ḡ)."""
        return {}
