"""Cross-covariances of many GPs at once against candidate rows they all share.

Every run of a BO setting (and every run's mismatch GP) evaluates its kernel on the same candidate
grid. For an ARD RBF kernel that structure turns R kernel evaluations, each on its own rescaled
copy of the candidates, into one matrix product. Used by the acquisition
(:mod:`dogbo.bo.acquisition`) and by the mismatch mean on a feature table (:mod:`dogbo.gp.mismatch`).
"""

from __future__ import annotations

import torch

from dogbo.gp.numerics import scaled_rbf

__all__ = ["SharedRBF"]


class SharedRBF:
    """Cross-covariances ``k(train, x)`` of an (optionally scaled) ARD RBF kernel, for candidate
    rows shared by every run: ``c x d -> R x n x c`` (:meth:`__call__`).

    With ``w_r = ℓ_r⁻²``, ``log k_r(z, x) = log s_r − ½ z²·w_r + (z w_r)·x − ½ x²·w_r``. For all runs
    at once the middle term is one matrix product of the ``Rn x d`` matrix ``z w`` (built once
    from the training inputs) with the block, and the last an ``R x d`` by ``d x c`` product; add,
    clamp, exp. The generic kernel call instead rescales a copy of the candidates per run. The
    result comes out run-major (``R x n x c``, contiguous), the layout in which per-run products
    such as ``L⁻¹ k`` are plain batched GEMMs.
    """

    def __init__(self, lengthscale: torch.Tensor, outputscale: torch.Tensor | None, train: torch.Tensor):
        R, n, d = train.shape
        train = train.detach()  # prediction only: no graph through the hyperparameters
        w = lengthscale.detach().reshape(-1, d).reciprocal().square().expand(R, d)  # R x d
        self.R, self.n = R, n
        self.zw = (train * w.unsqueeze(-2)).reshape(R * n, d).contiguous()  # Rn x d
        self.half_w = (-0.5 * w).contiguous()  # R x d
        scale = torch.ones(R, dtype=train.dtype) if outputscale is None else outputscale.detach().reshape(-1).expand(R)
        self.log_scale = scale.log().reshape(R, 1, 1)  # the largest value of log k
        self.bias = (scale.log().unsqueeze(-1) - 0.5 * (train.square() * w.unsqueeze(-2)).sum(-1)).reshape(R * n, 1)
        self.scale = scale

    @classmethod
    def of(cls, kernel, train: torch.Tensor) -> SharedRBF | None:
        """The fast form of ``kernel`` if it is RBF or Scale(RBF) on every input column (see
        :func:`~dogbo.gp.numerics.scaled_rbf`) and ``train`` is ``R x n x d``, else None."""
        found = scaled_rbf(kernel)
        if found is None or train.ndim != 3:
            return None
        return cls(found.rbf.lengthscale, found.outputscale, train)

    def __call__(self, xc: torch.Tensor) -> torch.Tensor:
        """``k(train_r, x)`` for the rows ``x`` of ``xc`` (``c x d``): ``R x n x c``."""
        c = xc.shape[0]
        log_k = torch.addmm(self.bias, self.zw, xc.T).view(self.R, self.n, c)  # R x n x c
        log_k.add_((self.half_w @ xc.square().T).unsqueeze(1))  # − ½ x²·w_r, shared by run r's n rows
        torch.minimum(log_k, self.log_scale, out=log_k)  # rounding may not push k above s
        return log_k.exp_()

    def per_run(self, xc: torch.Tensor) -> torch.Tensor:
        """``k(train_r, x_r)`` for rows that differ per run (``R x c x d``): ``R x n x c``.

        The same expansion per run: ``log k = bias_r + (z w)_r x_rᵀ − ½ x_r²·w_r``, as one batched
        GEMM (for low-dimensional features such as [φ_sim, ḡ_r] of the adjusted DoG kernel).
        """
        R, c, d = xc.shape
        zw = self.zw.view(R, self.n, d)
        quad = torch.bmm(self.half_w.unsqueeze(1), xc.square().transpose(-1, -2))  # R x 1 x c
        log_k = torch.baddbmm(self.bias.view(R, self.n, 1) + quad, zw, xc.transpose(-1, -2))
        torch.minimum(log_k, self.log_scale, out=log_k)
        return log_k.exp_()

    def diag(self) -> torch.Tensor:
        return self.scale.reshape(self.R, 1)
