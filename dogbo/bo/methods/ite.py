"""``ite``: Intelligent Trial and Error's map-based BO (M-BOA, Cully et al. 2015) on hardware.

The candidates are the elites of a MAP-Elites behaviour map (the setting's grid, one row per
filled cell) and the GP lives in behaviour-descriptor space: k(x, x′) = Matérn-5/2(b(x), b(x′))
with b the elite's descriptor scaled to [0, 1], a :class:`~dogbo.gp.kernels.DoGKernel` over a
descriptor table. Its prior mean is the cell's simulated performance ``(50 − cost_sim) / 25`` (the
outcome scale of every method), so after n trials

    μ(x) = P(x) + k(x)ᵀ (K + σ²ₙ I)⁻¹ (y − P(X)),    σ²(x) = k(x, x) − k(x)ᵀ (K + σ²ₙ I)⁻¹ k(x).

Hyperparameters are Cully's and are never fitted: length scale 0.4, unit signal variance, noise
variance 0.001. The next trial is the available cell of highest UCB μ + κσ (κ = 0.05); there are
no random initial trials, so the first trial is the map's best cell. A tried cell leaves the
candidates, as the grid points of the other methods do. Cully's stopping rule (``stop_rule``, off
in fixed-budget comparisons) ends a run once its best observed performance reaches
``stop_ratio`` (0.9) of the highest posterior mean; it only applies once that mean is positive
(a walker is predicted), since the ratio means nothing for negative performance.
"""

from __future__ import annotations

import math
import time

import torch
from botorch.models import SingleTaskGP
from gpytorch.kernels import MaternKernel, ScaleKernel

from dogbo.bo import acquisition
from dogbo.bo.methods import register
from dogbo.bo.methods.base import Method, Proposal, cost_to_y, torch_threads
from dogbo.bo.methods.cost_prior import TableMean
from dogbo.gp.features import FeatureTable
from dogbo.gp.kernels import DoGKernel


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or not (value >= 0 if allow_zero else value > 0):
        raise ValueError(
            f"ite option {name} must be a finite {'non-negative' if allow_zero else 'positive'} number; got {value!r}"
        )
    return value


@register
class IntelligentTrialAndError(Method):
    name = "ite"
    needs_cost = True
    needs_descriptor = True
    random_init = False

    def __init__(
        self,
        data,
        kappa: float = 0.05,
        lengthscale: float = 0.4,
        noise: float = 1e-3,
        variance: float = 1.0,
        stop_rule: bool = False,
        stop_ratio: float = 0.9,
    ):
        super().__init__(data)
        self.kappa = _positive("kappa", kappa, allow_zero=True)
        self.noise = _positive("noise", noise)
        self.variance = _positive("variance", variance)
        lengthscale = _positive("lengthscale", lengthscale)
        self.stop_ratio = _positive("stop_ratio", stop_ratio)
        if self.stop_ratio > 1:
            raise ValueError(f"ite option stop_ratio must lie in (0, 1]; got {stop_ratio!r}")
        self.stop_rule = bool(stop_rule)
        desc = data.descriptor
        if desc.ndim != 2 or desc.shape[0] != data.grid.shape[0]:
            raise ValueError(
                f"descriptors must be N x k with N = {data.grid.shape[0]} grid rows; got {tuple(desc.shape)}"
            )
        if data.grid.shape[0] < 2:
            raise ValueError(f"a behaviour map needs at least 2 filled cells; got {data.grid.shape[0]}")
        if not torch.isfinite(desc).all() or desc.min() < 0 or desc.max() > 1:
            raise ValueError("behaviour descriptors must be finite and normalised to [0, 1]")
        self.prior = cost_to_y(data.cost_sim.to(torch.float64))  # N, performance predicted by simulation
        self.lengthscale = lengthscale
        self.descriptors = FeatureTable(data.grid, desc.to(torch.float64))
        self.prior_table = FeatureTable(data.grid, self.prior.unsqueeze(-1))
        self._trace: dict[str, torch.Tensor] = {}

    def model(self, X, Y):
        """The M-BOA GP with Cully's fixed hyperparameters (nothing in it is ever fitted)."""
        matern = MaternKernel(nu=2.5)
        matern.lengthscale = self.lengthscale
        base = ScaleKernel(matern)
        base.outputscale = self.variance
        model = SingleTaskGP(
            X,
            Y,
            covar_module=DoGKernel(self.descriptors, base_kernel=base),
            mean_module=TableMean(self.prior_table),
            outcome_transform=None,
        )
        model.likelihood.noise = self.noise
        model.requires_grad_(False)
        return model

    def propose(self, X, Y, costs, available, options):
        t0 = time.perf_counter()
        R, N = available.shape
        grid = self.data.grid
        if X is None:  # no trial yet: the posterior is the prior
            mean = self.prior.unsqueeze(0).expand(R, N)
            var = torch.full((R, N), self.variance, dtype=torch.float64)
        else:
            model = self.model(X, Y)
            model.eval()
            with torch_threads(options.acq_threads):
                mean, var = acquisition.marginal_posterior(model, grid.unsqueeze(0), chunk=options.chunk)
        t1 = time.perf_counter()
        ucb = mean + self.kappa * var.sqrt()
        idx = ucb.masked_fill(~available, float("-inf")).argmax(-1)
        stop = None
        if self.stop_rule and Y is not None:
            best_seen = Y.squeeze(-1).max(-1).values
            best_pred = mean.max(-1).values
            stop = (best_pred > 0) & (best_seen >= self.stop_ratio * best_pred)
        rows = torch.arange(R)
        self._trace = {"ucb": ucb[rows, idx], "prior_cost": self.data.cost_sim[idx], "desc": self.data.descriptor[idx]}
        return Proposal(index=idx, fitted=False, stop=stop, fit_s=t1 - t0, acq_s=time.perf_counter() - t1)

    def trace(self):
        return dict(self._trace)
