"""Discrete Log Expected Improvement over a fixed candidate grid, for a batch of GPs at once.

The candidate grid is shared by every run of a setting, so candidates go in as ``1 x N x d`` and
broadcast against each run's ``R x n x d`` training inputs; posterior means and variances are
computed from the model's own mean, kernel and noise with one Cholesky factor per run, in chunks
of the grid: only ``R x chunk x n`` kernel blocks exist at a time, never an ``N x N`` covariance.
"""

from __future__ import annotations

import logging

import torch
from botorch.models import SingleTaskGP

from dogbo.gp import numerics
from dogbo.gp.compat import log_ei_helper
from dogbo.gp.crosscov import SharedRBF

log = logging.getLogger("dogbo.acquisition")

DEFAULT_CHUNK = 2_000  # rows per block: small blocks stay in the allocator's cache (docs/kernels.md, "Measured")
MIN_STD = 1e-9
_PHI0 = 0.3989422804014327  # standard normal density at 0
_BOUND_SLACK = 1e-9  # rounding room in the EI bound, so a pivot never prunes itself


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
    L = stable_cholesky(K)
    resid = (train_y - mean_module(train_x)).unsqueeze(-1)
    alpha = torch.cholesky_solve(resid, L)  # R x n x 1
    eye = torch.eye(L.shape[-1], dtype=L.dtype).expand_as(L)
    Linv = torch.linalg.solve_triangular(L, eye, upper=False)  # R x n x n
    fast, features = _fast_cross_covariance(kernel, train_x) if fast_rbf and X.shape[0] == 1 else (None, None)
    # [αᵀ; L⁻¹] (R x (n+1) x n) against a run-major block k (R x n x c): the mean's k·α and the
    # variance's L⁻¹k in one batched product
    A = torch.cat([alpha.transpose(-1, -2), Linv], dim=-2).contiguous()
    Linv_t = Linv.transpose(-1, -2).contiguous()
    R, N = train_y.shape[0], X.shape[-2]
    mean = torch.empty(R, N, dtype=train_y.dtype)
    variance = torch.empty(R, N, dtype=train_y.dtype)
    for start in range(0, N, chunk):
        xc = X[..., start : start + chunk, :]
        stop = start + xc.shape[-2]
        if fast is not None:
            if features is None:
                k = fast(xc[0])
            else:  # the features of the block: shared by all runs (1 x c x m) or per run (R x c x m)
                fc = features(xc)
                k = fast(fc[0]) if fc.shape[0] == 1 else fast.per_run(fc)
            out = torch.bmm(A, k)  # R x (n+1) x c
            mean[:, start:stop] = mean_module(xc) + out[:, 0]
            variance[:, start:stop] = (fast.diag() - out[:, 1:].square_().sum(1)).clamp_min_(MIN_STD**2)
            continue
        kxs = kernel(xc, train_x).to_dense()  # R x c x n
        kdiag = kernel(xc, xc, diag=True)
        mean[:, start:stop] = mean_module(xc) + (kxs @ alpha).squeeze(-1)
        v = kxs @ Linv_t  # R x c x n, rows of (L⁻¹ k)ᵀ
        variance[:, start:stop] = (kdiag - v.square_().sum(-1)).clamp_min_(MIN_STD**2)
    return mean, variance


def stable_cholesky(K: torch.Tensor) -> torch.Tensor:
    """Cholesky factors of ``R x n x n`` posterior covariances, through
    :func:`~dogbo.gp.numerics.psd_cholesky` (GPyTorch's jitter policy, only on the runs that
    need it; a defence: the one case seen, a DoG lengthscale fitted to 2e-6, is prevented by the
    kernels' lengthscale floor). Logs the runs that needed jitter; raises ``ValueError``, naming
    the runs, for a non-finite matrix or one that no jitter makes definite."""
    try:
        L, _, jittered = numerics.psd_cholesky(K)
    except numerics.FactorizationError as err:
        raise ValueError(f"posterior covariance of runs {err.members} is {err.reason}{err.detail}") from None
    if jittered is not None:
        log.warning(
            "acquisition: runs %s needed diagonal jitter to factorise their posterior covariance",
            torch.nonzero(jittered.reshape(-1)).reshape(-1).tolist(),
        )
    return L


def _fast_cross_covariance(kernel, train_x: torch.Tensor):
    """``(SharedRBF, features)`` for the kernels with a fast cross-covariance, else ``(None, None)``.

    An RBF(-ARD) kernel on x (optionally scaled) needs no features (``features`` is None); a
    feature kernel such as :class:`~dogbo.gp.kernels.DoGKernel` (or the adjusted one) with an RBF
    base kernel works on its features: ``features(xc)`` maps a ``1 x c x d`` block to ``1 x c x m``
    or ``R x c x m``.
    """
    found = numerics.scaled_rbf(kernel, features=True)
    if found is None or train_x.ndim != 3:
        return None, None
    inner = found.features
    if inner is None:
        return SharedRBF(found.rbf.lengthscale, found.outputscale, train_x), None
    fast = SharedRBF(found.rbf.lengthscale, found.outputscale, inner.features(train_x))
    return fast, lambda xc: inner.features(xc, cache=False)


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
    sigma = var.sqrt_()  # in place: the posterior's buffers are ours
    mean.masked_fill_(~available, float("-inf"))
    rows = torch.arange(mean.shape[0])
    a = mean.argmax(-1)
    b = sigma.masked_fill(~available, float("-inf")).argmax(-1)
    # Only candidates that may beat the better of a (best mean) and b (best std) are evaluated:
    # - EI grows with both the mean and the std, so a point dominated by a or b in both loses;
    # - EI(μ, σ) ≤ max(μ − f, 0) + σ φ(0), so a point whose bound is below EI(a or b) loses.
    # Both rules are exact: the argmax is that of LogEI over every available point (tested).
    pivots = torch.stack([a, b], -1)  # R x 2
    m_p, s_p = mean.gather(-1, pivots), sigma.gather(-1, pivots)
    best = best_f.unsqueeze(-1)
    ei_p = _log_ei(m_p, s_p, best).max(-1, keepdim=True).values.exp()  # R x 1 (0 if it underflows)
    keep = (mean - best).clamp_min_(0.0).add_(sigma * _PHI0) >= ei_p * (1.0 - _BOUND_SLACK)
    keep &= available
    for j in range(2):
        keep &= ~((mean <= m_p[:, j : j + 1]) & (sigma <= s_p[:, j : j + 1]))
    keep[rows, a] = True
    keep[rows, b] = True
    r_idx, c_idx = keep.nonzero(as_tuple=True)
    acq = torch.full_like(mean, float("-inf"))
    acq[r_idx, c_idx] = _log_ei(mean[r_idx, c_idx], sigma[r_idx, c_idx], best_f[r_idx])
    value, index = acq.max(-1)
    return index, value


def _log_ei(mean: torch.Tensor, sigma: torch.Tensor, best_f: torch.Tensor) -> torch.Tensor:
    return log_ei_helper((mean - best_f) / sigma) + sigma.log()
