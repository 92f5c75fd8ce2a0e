"""Discrete Log Expected Improvement over a fixed candidate grid, for a batch of GPs at once.

The candidate grid is shared by every run of a setting, so candidates go in as ``1 x N x d`` and
broadcast against each run's ``R x n x d`` training inputs; posterior means and variances are
computed from the model's own mean, kernel and noise with one Cholesky factor per run, in chunks
of the grid: only ``R x chunk x n`` kernel blocks exist at a time, never an ``N x N`` covariance.
"""

from __future__ import annotations

import torch
from botorch.acquisition.analytic import _log_ei_helper
from botorch.models import SingleTaskGP

DEFAULT_CHUNK = 2_000  # small blocks stay in the allocator cache: 1.7x faster than 20k rows here
MIN_STD = 1e-9


@torch.no_grad()
def marginal_posterior(model: SingleTaskGP, X: torch.Tensor, chunk: int = DEFAULT_CHUNK):
    """Posterior mean and variance of a batched ``SingleTaskGP`` at each row of ``X`` separately.

    Args:
      model: a (batched, ``batch_shape = R``) SingleTaskGP without outcome or input transforms.
      X: ``1 x N x d`` (shared candidates) or ``R x N x d``.
      chunk: rows of ``X`` per kernel block.

    Returns:
      mean, variance: ``R x N`` each, in the model's outcome units.
    """
    if getattr(model, "outcome_transform", None) is not None or getattr(model, "input_transform", None) is not None:
        raise ValueError("marginal_posterior expects a model without outcome/input transforms")
    train_x = model.train_inputs[0]  # R x n x d
    train_y = model.train_targets  # R x n
    kernel, mean_module = model.covar_module, model.mean_module
    noise = model.likelihood.noise  # R x 1 (or R x n)
    K = kernel(train_x, train_x).to_dense()
    K = K + torch.diag_embed(noise.expand(train_y.shape))
    L = torch.linalg.cholesky(K)
    resid = (train_y - mean_module(train_x)).unsqueeze(-1)
    alpha = torch.cholesky_solve(resid, L)  # R x n x 1
    R, N = train_y.shape[0], X.shape[-2]
    mean = torch.empty(R, N, dtype=train_y.dtype)
    variance = torch.empty(R, N, dtype=train_y.dtype)
    for start in range(0, N, chunk):
        xc = X[..., start:start + chunk, :]
        stop = start + xc.shape[-2]
        kxs = kernel(xc, train_x).to_dense()  # R x c x n
        mean[:, start:stop] = mean_module(xc) + (kxs @ alpha).squeeze(-1)
        v = torch.linalg.solve_triangular(L, kxs.transpose(-1, -2), upper=False)  # R x n x c
        kdiag = kernel(xc, xc, diag=True)
        variance[:, start:stop] = (kdiag - v.square_().sum(-2)).clamp_min_(MIN_STD ** 2)
    return mean, variance


@torch.no_grad()
def log_expected_improvement(mean: torch.Tensor, variance: torch.Tensor, best_f: torch.Tensor) -> torch.Tensor:
    """Log EI of maximisation, ``R x N``, given marginal means/variances and ``best_f`` (``R``)."""
    return _log_ei(mean, variance.sqrt(), best_f.unsqueeze(-1))


@torch.no_grad()
def maximize_discrete_log_ei(
    model: SingleTaskGP,
    candidates: torch.Tensor,
    available: torch.Tensor,
    best_f: torch.Tensor,
    chunk: int = DEFAULT_CHUNK,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Index of the candidate with the highest LogEI per run, among the available ones.

    Args:
      model: batched SingleTaskGP, ``batch_shape = R``.
      candidates: ``N x d`` grid shared by all runs.
      available: ``R x N`` bool, False where a run already evaluated the point.
      best_f: ``R`` best observed value per run (maximisation).

    Returns:
      index (``R``, long) and its LogEI value (``R``).
    """
    if not available.any(-1).all():
        raise ValueError("a run has no candidate left on the grid")
    mean, var = marginal_posterior(model, candidates.unsqueeze(0), chunk=chunk)
    sigma = var.sqrt()
    # EI grows with both the mean and the standard deviation, so its maximiser is never dominated
    # in both; evaluating LogEI only on points not dominated by the best-mean or the best-std
    # point of each run gives the same argmax for a fraction of the cost
    mean = mean.masked_fill(~available, float("-inf"))
    sig = sigma.masked_fill(~available, float("-inf"))
    rows = torch.arange(mean.shape[0])
    a, b = mean.argmax(-1), sig.argmax(-1)
    keep = available.clone()
    for j in (a, b):
        keep &= ~((mean <= mean[rows, j, None]) & (sig <= sig[rows, j, None]))
    keep[rows, a] = True
    keep[rows, b] = True
    acq = torch.full_like(mean, float("-inf"))
    acq[keep] = _log_ei(mean[keep], sigma[keep], best_f.unsqueeze(-1).expand_as(mean)[keep])
    value, index = acq.max(-1)
    return index, value


def _log_ei(mean: torch.Tensor, sigma: torch.Tensor, best_f: torch.Tensor) -> torch.Tensor:
    return _log_ei_helper((mean - best_f) / sigma) + sigma.log()
