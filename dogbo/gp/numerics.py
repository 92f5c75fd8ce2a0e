r"""Numerics shared by the GP and BO layers: one jittered Cholesky, one test for an (optionally
scaled) RBF kernel, one chunked posterior mean.

* :func:`psd_cholesky` -- Cholesky factors of a batch of covariances with GPyTorch's jitter policy
  (:func:`linear_operator.utils.cholesky.psd_safe_cholesky`: ``cholesky_jitter`` on the diagonal,
  times 10 per try, ``cholesky_max_tries`` tries, only on the members that need it), for the
  fits' lean marginal likelihood and the acquisition's posterior.  A member that no jitter
  factorises either raises (naming it) or is returned as failed, so one bad member of a batch
  does not take the others down.
* :func:`scaled_rbf` -- is this kernel ``RBFKernel``, ``ScaleKernel(RBFKernel)``, or (through a
  feature kernel such as :class:`~dogbo.gp.kernels.DoGKernel`) an RBF on features?  The fast
  cross-covariances, the lean marginal likelihood and the acquisition all ask this.
* :func:`chunked_posterior_mean` -- :math:`\mu + k(x, X)^\top \alpha` over many rows, a block of
  rows at a time, so only ``batch x n x chunk`` cross-covariances ever exist.

This module imports only torch, GPyTorch and linear_operator.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from gpytorch.kernels import Kernel, RBFKernel, ScaleKernel
from linear_operator import settings as lo_settings
from linear_operator.utils.cholesky import psd_safe_cholesky
from linear_operator.utils.errors import NotPSDError
from torch import Tensor

__all__ = [
    "CHUNK_ELEMENTS",
    "MEAN_CHUNK_ROWS",
    "CholeskyFactor",
    "FactorizationError",
    "ScaledRBF",
    "chunked_posterior_mean",
    "psd_cholesky",
    "scaled_rbf",
]

#: Rows per block of :func:`chunked_posterior_mean` (upper bound): small blocks stay in the
#: allocator's cache (measured in docs/kernels.md, "Measured").
MEAN_CHUNK_ROWS = 2_000
#: Element budget of one ``batch x n x rows`` cross-covariance block of :func:`chunked_posterior_mean`.
CHUNK_ELEMENTS = 1 << 23


# --------------------------------------------------------------------------------------------
# Cholesky
# --------------------------------------------------------------------------------------------


class CholeskyFactor(NamedTuple):
    """Result of :func:`psd_cholesky`.

    ``L``: lower factors, the shape of the input. ``failed``: bool of the batch shape, the members
    that could not be factorised (their ``L`` is the identity), or None if none failed.
    ``jittered``: bool of the batch shape, the members that needed jitter, or None.
    """

    L: Tensor
    failed: Tensor | None
    jittered: Tensor | None


class FactorizationError(ValueError):
    """Members of a batch of covariances that :func:`psd_cholesky` could not factorise.

    ``members``: their indices into the flattened batch; ``reason``: ``"not finite"`` or
    ``"not positive definite"``; ``detail``: the rest of the message (the jitter tried).
    """

    def __init__(self, members: list[int], reason: str, detail: str = ""):
        self.members, self.reason, self.detail = members, reason, detail
        super().__init__(f"matrices {members} of the batch are {reason}{detail}")


def psd_cholesky(K: Tensor, *, isolate: bool = False) -> CholeskyFactor:
    """Cholesky factors of ``batch_shape x n x n`` covariances, with jitter only where needed.

    Every member is first factorised as it is.  A member that fails gets GPyTorch's jitter
    policy: :func:`~linear_operator.utils.cholesky.psd_safe_cholesky` on that member alone (the
    jitter of ``linear_operator.settings.cholesky_jitter`` -- 1e-8 for float64, 1e-6 for float32
    -- times 10 per try, ``cholesky_max_tries`` tries, a ``NumericalWarning`` per try); the other
    members are untouched, bit for bit.

    Args:
        K: ``batch_shape x n x n`` symmetric matrices (``n x n`` allowed).
        isolate: what to do with a member that is not finite or that no jitter makes positive
            definite: False (default) raises :class:`FactorizationError` naming the members;
            True returns it in ``failed`` with an identity factor, so a caller can give that
            member alone a NaN value (the lean marginal likelihood's batched fits do).

    Returns:
        :class:`CholeskyFactor` ``(L, failed, jittered)``.

    Example:
        >>> import warnings
        >>> K = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
        >>> K[1] = 1.0  # rank one: needs jitter
        >>> with warnings.catch_warnings():
        ...     warnings.simplefilter("ignore")  # psd_safe_cholesky's NumericalWarning per try
        ...     L, failed, jittered = psd_cholesky(K)
        >>> jittered.tolist(), failed
        ([False, True], None)
    """
    if K.dim() < 2 or K.shape[-1] != K.shape[-2]:
        raise ValueError(f"expected batch_shape x n x n matrices, got shape {tuple(K.shape)}")
    L, info = torch.linalg.cholesky_ex(K)
    if not bool(info.any()):
        return CholeskyFactor(L, None, None)
    n = K.shape[-1]
    batch = K.shape[:-2]
    flat_K = K.reshape(-1, n, n)
    flat_L = L.reshape(-1, n, n).clone()
    todo = torch.nonzero(info.reshape(-1)).reshape(-1)
    failed = torch.zeros(flat_K.shape[0], dtype=torch.bool, device=K.device)
    jittered = torch.zeros_like(failed)
    finite = torch.isfinite(flat_K[todo]).flatten(1).all(-1)
    if not bool(finite.all()):
        if not isolate:
            raise FactorizationError(todo[~finite].tolist(), "not finite")
        failed[todo[~finite]] = True
    todo = todo[finite]
    if todo.numel():
        jittered[todo] = True
        try:  # all at once: psd_safe_cholesky adds jitter only to the members still failing
            flat_L[todo] = psd_safe_cholesky(flat_K[todo])
        except NotPSDError:  # some member stays indefinite: find which, one at a time
            for i in todo.tolist():
                try:
                    flat_L[i] = psd_safe_cholesky(flat_K[i])
                except NotPSDError:
                    failed[i] = True
    if bool(failed.any()):
        if not isolate:
            top = lo_settings.cholesky_jitter.value(K.dtype) * 10 ** (lo_settings.cholesky_max_tries.value() - 1)
            raise FactorizationError(
                torch.nonzero(failed).reshape(-1).tolist(),
                "not positive definite",
                f" even with jitter of {top:.0e} on the diagonal (linear_operator.settings.cholesky_jitter, "
                "cholesky_max_tries)",
            )
        flat_L[failed] = torch.eye(n, dtype=K.dtype, device=K.device)
    jittered &= ~failed
    return CholeskyFactor(
        flat_L.reshape(K.shape),
        failed.reshape(batch) if bool(failed.any()) else None,
        jittered.reshape(batch) if bool(jittered.any()) else None,
    )


# --------------------------------------------------------------------------------------------
# RBF kernels
# --------------------------------------------------------------------------------------------


class ScaledRBF(NamedTuple):
    """What :func:`scaled_rbf` found: the ``rbf``, the wrapping ``scale`` kernel (or None) and
    the feature kernel between them (or None), e.g. ``ScaleKernel(DoGKernel(RBFKernel))``."""

    rbf: RBFKernel
    scale: ScaleKernel | None
    features: Kernel | None

    @property
    def outputscale(self) -> Tensor | None:
        """The outputscale, ``batch_shape`` (None without a ScaleKernel)."""
        return None if self.scale is None else self.scale.outputscale


def is_feature_kernel(kernel: object) -> bool:
    """A kernel on features of its inputs: it has ``features(x)`` and a ``base_kernel`` acting on
    them (:class:`~dogbo.gp.kernels.DoGKernel` and its subclasses)."""
    return (
        isinstance(kernel, Kernel)
        and callable(getattr(kernel, "features", None))
        and isinstance(getattr(kernel, "base_kernel", None), Kernel)
    )


def scaled_rbf(kernel: Kernel, *, features: bool = False) -> ScaledRBF | None:
    """``kernel`` as ``RBFKernel`` or ``ScaleKernel(RBFKernel)`` acting on all input columns, else None.

    With ``features=True`` an RBF on the features of a feature kernel (``FeatureKernel(RBF)`` or
    ``ScaleKernel(FeatureKernel(RBF))``, see :func:`is_feature_kernel`) is recognised too.  Only
    the exact classes count (a subclass may change ``forward``), and none of the kernels involved
    may have ``active_dims``.
    """
    scale = None
    if type(kernel) is ScaleKernel and kernel.active_dims is None:
        scale, kernel = kernel, kernel.base_kernel
    inner = None
    if features and is_feature_kernel(kernel) and kernel.active_dims is None:
        inner, kernel = kernel, kernel.base_kernel
    if type(kernel) is not RBFKernel or kernel.active_dims is not None:
        return None
    return ScaledRBF(kernel, scale, inner)


# --------------------------------------------------------------------------------------------
# Posterior means
# --------------------------------------------------------------------------------------------


def chunked_posterior_mean(
    cross_covariance: Callable[[Tensor], Tensor],
    rows: Tensor,
    alpha: Tensor,
    constant: Tensor,
    *,
    chunk_rows: int | None = None,
) -> Tensor:
    r"""Posterior mean :math:`\mu + k(x, X)^\top \alpha` of an exact GP at every row ``x`` of ``rows``.

    Args:
        cross_covariance: ``block -> k(X, block)``, ``batch x n x c`` for a block of ``c`` rows
            (``... x c x d``); a transposed view of GPyTorch's ``kernel(block, X)`` is fine.
        rows: ``... x N x d``, split into blocks along dimension ``-2``.
        alpha: ``batch x n``, :math:`(K + \Sigma)^{-1}(y - \mu(X))`, e.g. GPyTorch's
            ``prediction_strategy.mean_cache``.
        constant: ``batch``, the prior mean (constant in x).
        chunk_rows: rows per block; default :data:`MEAN_CHUNK_ROWS`, fewer if one block would
            exceed :data:`CHUNK_ELEMENTS` elements.

    Returns:
        ``batch x N`` means, computed under ``torch.no_grad()``.

    Example:
        >>> from gpytorch.kernels import RBFKernel
        >>> k = RBFKernel()
        >>> X, alpha = torch.rand(5, 1), torch.randn(5)
        >>> mean = chunked_posterior_mean(lambda xc: k(X, xc).to_dense(), torch.rand(7, 1), alpha,
        ...                               torch.tensor(0.0))
        >>> mean.shape
        torch.Size([7])
    """
    batch, n = alpha.shape[:-1], alpha.shape[-1]
    N = rows.shape[-2]
    cap = MEAN_CHUNK_ROWS if chunk_rows is None else chunk_rows
    width = max(batch.numel(), rows.shape[:-2].numel()) * n  # elements per row of a block
    chunk = max(1, min(cap, CHUNK_ELEMENTS // max(1, width)))
    a = alpha.unsqueeze(-1)  # batch x n x 1
    c0 = constant.unsqueeze(-1)  # batch x 1
    out = None
    with torch.no_grad():
        for start in range(0, N, chunk):
            K = cross_covariance(rows[..., start : start + chunk, :])  # batch x n x c
            block = c0 + (K.transpose(-1, -2) @ a).squeeze(-1)  # batch x c
            if out is None:
                out = block.new_empty(*block.shape[:-1], N)
            out[..., start : start + block.shape[-1]] = block
    if out is None:
        return alpha.new_zeros(*batch, 0)
    return out
