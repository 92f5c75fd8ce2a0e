"""Cross-covariances of many GPs at once against candidate rows they all share.

Every run of a BO setting (and every run's mismatch GP) evaluates its kernel on the same candidate
grid. For an ARD RBF kernel that structure turns R kernel evaluations, each on its own rescaled
copy of the candidates, into one matrix product. Used by the acquisition
(:mod:`dogbo.bo.acquisition`) and by the mismatch mean on a feature table (:mod:`dogbo.kernels`).
"""

from __future__ import annotations

import torch
from gpytorch.kernels import RBFKernel, ScaleKernel

__all__ = ["SharedRBF"]


class SharedRBF:
    """Cross-covariances ``k(x, train)`` of an (optionally scaled) ARD RBF kernel, for candidate
    rows shared by every run: ``c x d -> R x c x n``.

    With ``w_r = ℓ_r⁻²``, ``log k_r(x, z) = log s_r − ½ (x²·w_r − 2 x·(z w_r) + z²·w_r)``. For all
    runs at once that is one matrix product of ``[x, x²]`` (``c x 2d``) with a ``2d x Rn`` matrix
    built once from the training inputs, plus a row of constants, so a block costs one GEMM, a
    clamp and an exp; the generic kernel call instead rescales a copy of the candidates per run.
    """

    def __init__(self, lengthscale: torch.Tensor, outputscale: torch.Tensor | None, train: torch.Tensor):
        R, n, d = train.shape
        train = train.detach()  # prediction only: no graph through the hyperparameters
        w = lengthscale.detach().reshape(-1, d).reciprocal().square().expand(R, d)  # R x d
        self.R, self.n = R, n
        zw = (train * w.unsqueeze(-2)).reshape(R * n, d)  # Rn x d
        w_rep = w.repeat_interleave(n, dim=0)  # Rn x d
        self.weights = torch.cat([zw, -0.5 * w_rep], dim=-1).T.contiguous()  # 2d x Rn
        scale = (torch.ones(R, dtype=train.dtype) if outputscale is None
                 else outputscale.detach().reshape(-1).expand(R))
        self.log_scale = scale.log().repeat_interleave(n)  # Rn: the largest value of log k
        self.bias = self.log_scale - 0.5 * (train.square() * w.unsqueeze(-2)).sum(-1).reshape(R * n)
        self.scale = scale

    @classmethod
    def of(cls, kernel, train: torch.Tensor) -> "SharedRBF | None":
        """The fast form of ``kernel`` if it is RBF or Scale(RBF) on every input column, else None."""
        outputscale = None
        if type(kernel) is ScaleKernel and kernel.active_dims is None:
            outputscale, kernel = kernel.outputscale, kernel.base_kernel
        if type(kernel) is not RBFKernel or kernel.active_dims is not None or train.ndim != 3:
            return None
        return cls(kernel.lengthscale, outputscale, train)

    def __call__(self, xc: torch.Tensor) -> torch.Tensor:
        c = xc.shape[0]
        log_k = torch.addmm(self.bias, torch.cat([xc, xc.square()], dim=-1), self.weights)  # c x Rn
        torch.minimum(log_k, self.log_scale, out=log_k)  # rounding may not push k above s
        return log_k.exp_().reshape(c, self.R, self.n).transpose(0, 1)  # R x c x n (a view)

    def diag(self) -> torch.Tensor:
        return self.scale.reshape(self.R, 1)
