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

from dogbo.crosscov import SharedRBF

DEFAULT_CHUNK = 2_000  # small blocks stay in the allocator cache: 1.7x faster than 20k rows here
MIN_STD = 1e-9


@torch.no_grad()
def marginal_posterior(model: SingleTaskGP, X: torch.Tensor, chunk: int = DEFAULT_CHUNK, fast_rbf: bool = True):
    """Posterior mean and variance of a batched ``SingleTaskGP`` at each row of ``X`` separately.

    Args:
      model: a (batched, ``batch_shape = R``) SingleTaskGP without outcome or input transforms.
      X: ``1 x N x d`` (shared candidates) or ``R x N x d``.
      chunk: rows of ``X`` per kernel block.
      fast_rbf: use :class:`SharedRBF` where it applies (False: always the kernel's own call).

    Returns:
      mean, variance: ``R x N`` each, in the model's outcome units.

    The variance uses ``L⁻¹`` formed once per run (``n x n``), so each block costs matrix products
    rather than triangular solves; an RBF-ARD kernel on shared candidates takes :class:`SharedRBF`.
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
    eye = torch.eye(L.shape[-1], dtype=L.dtype).expand_as(L)
    Linv = torch.linalg.solve_triangular(L, eye, upper=False)  # R x n x n
    fast = SharedRBF.of(kernel, train_x) if fast_rbf and X.shape[0] == 1 else None
    # [αᵀ; L⁻¹] (R x (n+1) x n) against a run-major block k (R x n x c): the mean's k·α and the
    # variance's L⁻¹k in one batched product
    A = torch.cat([alpha.transpose(-1, -2), Linv], dim=-2).contiguous()
    Linv_t = Linv.transpose(-1, -2).contiguous()
    R, N = train_y.shape[0], X.shape[-2]
    mean = torch.empty(R, N, dtype=train_y.dtype)
    variance = torch.empty(R, N, dtype=train_y.dtype)
    for start in range(0, N, chunk):
        xc = X[..., start:start + chunk, :]
        stop = start + xc.shape[-2]
        if fast is not None:
            out = torch.bmm(A, fast(xc[0]))  # R x (n+1) x c
            mean[:, start:stop] = mean_module(xc) + out[:, 0]
            variance[:, start:stop] = (fast.diag() - out[:, 1:].square_().sum(1)).clamp_min_(MIN_STD ** 2)
            continue
        kxs = kernel(xc, train_x).to_dense()  # R x c x n
        kdiag = kernel(xc, xc, diag=True)
        mean[:, start:stop] = mean_module(xc) + (kxs @ alpha).squeeze(-1)
        v = kxs @ Linv_t  # R x c x n, rows of (L⁻¹ k)ᵀ
        variance[:, start:stop] = (kdiag - v.square_().sum(-1)).clamp_min_(MIN_STD ** 2)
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
    fast_rbf: bool = True,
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
    mean, var = marginal_posterior(model, candidates.unsqueeze(0), chunk=chunk, fast_rbf=fast_rbf)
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
