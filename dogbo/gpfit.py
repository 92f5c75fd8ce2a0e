"""Hyperparameter fits of batched exact GPs, with a lean marginal likelihood for RBF kernels.

:func:`fit` runs BoTorch's ``fit_gpytorch_mll`` unchanged: the same parameters, bounds,
L-BFGS-B options, per-member batched optimiser and retries. What changes, for a model it
recognises, is how each loss evaluation is computed. GPyTorch evaluates the exact marginal
likelihood through lazy kernel tensors, linear operators and a ``MultivariateNormal``; for the
small, many-member GPs of a lockstep BO setting (``R`` runs of ``n ≈ 20`` points) that machinery,
not the arithmetic, is the cost: about 5 ms per evaluation and several hundred evaluations per
fit. :class:`ExactRBFLoss` computes the same function,

    −(log N(y; μ, s·exp(−½ D(x/ℓ)) + Σ) + Σ log p(θ)) / n      (one value per batch member)

with a handful of dense tensor operations (``D`` the squared distances, computed as GPyTorch's
``sq_dist`` does, ``Σ`` the likelihood's noise, the priors exactly as
``ExactMarginalLogLikelihood`` adds them), and hands it to BoTorch through its
``compute_custom_loss`` hook. Values agree with GPyTorch's to rounding (tested), so the fitted
hyperparameters are the ones BoTorch's own path finds.

Recognised: a ``SingleTaskGP``-like ``ExactGP`` with one batched input tensor
(``batch_shape x n x d``), no input transform, a ``RBFKernel`` or ``ScaleKernel(RBFKernel)`` on all
columns, any mean module, and a ``GaussianLikelihood`` or ``FixedNoiseGaussianLikelihood``
(without learned extra noise). Anything else is fitted through GPyTorch's own loss.
"""

from __future__ import annotations

import logging
import math
import warnings

import torch
from botorch.exceptions.errors import ModelFittingError
from botorch.exceptions.warnings import InputDataWarning, OptimizationWarning
from botorch.fit import fit_gpytorch_mll
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.likelihoods import FixedNoiseGaussianLikelihood, GaussianLikelihood
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import LogNormalPrior
from linear_operator.utils.cholesky import psd_safe_cholesky

__all__ = ["ExactRBFLoss", "fit"]

log = logging.getLogger("dogbo.gpfit")

_LOG_2PI = math.log(2.0 * math.pi)


class ExactRBFLoss:
    """The negative exact marginal log likelihood per batch member of an RBF GP, divided by n.

    Call it with no arguments: it reads the model's current hyperparameters and training data
    and returns a ``batch_shape`` tensor with a graph to the hyperparameters. Build it with
    :meth:`of`, which returns None for a model outside the recognised family.
    """

    def __init__(self, model, rbf: RBFKernel, scale: ScaleKernel | None):
        self.model = model
        self.rbf = rbf
        self.scale = scale
        # the modules and priors do not change during a fit; their values are read on every call
        self._priors = [(module, prior, closure) for _, module, prior, closure, _ in model.named_priors()]

    @classmethod
    def of(cls, model) -> "ExactRBFLoss | None":
        """The lean loss of ``model``, or None if it is not a model this loss computes exactly."""
        kernel = getattr(model, "covar_module", None)
        lik = getattr(model, "likelihood", None)
        inputs = getattr(model, "train_inputs", None)
        if kernel is None or lik is None or inputs is None or len(inputs) != 1:
            return None
        if getattr(model, "input_transform", None) is not None:
            return None
        if list(model.added_loss_terms()):
            return None
        scale = None
        if type(kernel) is ScaleKernel and kernel.active_dims is None:
            scale, kernel = kernel, kernel.base_kernel
        if type(kernel) is not RBFKernel or kernel.active_dims is not None:
            return None
        if type(lik) is GaussianLikelihood:
            pass
        elif type(lik) is FixedNoiseGaussianLikelihood:
            if lik.second_noise_covar is not None:
                return None
        else:
            return None
        X = inputs[0]
        if X.ndim < 2 or kernel.ard_num_dims not in (None, X.shape[-1]):
            return None
        return cls(model, kernel, scale)

    def _noise(self, n: int) -> torch.Tensor:
        """The likelihood's noise variances, ``batch_shape x n``."""
        lik = self.model.likelihood
        if type(lik) is GaussianLikelihood:
            return lik.noise.expand(*lik.noise.shape[:-1], n)  # batch_shape x 1 -> x n
        return lik.noise  # fixed: batch_shape x n

    def __call__(self, **_: object) -> torch.Tensor:
        model = self.model
        X = model.train_inputs[0]  # batch_shape x n x d
        y = model.train_targets  # batch_shape x n
        n = X.shape[-2]
        batch = torch.broadcast_shapes(X.shape[:-2], self.rbf.batch_shape)
        X = X.expand(*batch, *X.shape[-2:])
        ls = self.rbf.lengthscale.expand(*batch, 1, X.shape[-1])
        if self.scale is not None:
            scale = self.scale.outputscale.expand(batch)
        else:
            scale = torch.ones(batch, dtype=X.dtype, device=X.device)
        noise = self._noise(n).expand(*batch, n)
        mean = model.mean_module(X).expand(*batch, n)
        ll = _RBFLogLikelihood.apply(X, ls, scale, noise, mean, y.expand(*batch, n))
        # the priors, as ExactMarginalLogLikelihood adds them: summed per batch member
        for module, prior, closure in self._priors:
            term = _log_prior(prior, closure(module))
            ll = ll + term.reshape(*term.shape[:ll.ndim], -1).sum(-1)
        return -ll / n


def _log_prior(prior, value: torch.Tensor) -> torch.Tensor:
    """``prior.log_prob(value)``; a log-normal prior (BoTorch's defaults) in closed form, without
    the distribution machinery: ``−log x − log σ − ½ log 2π − (log x − μ)² / 2σ²``."""
    if type(prior) is LogNormalPrior:
        log_x = value.log()
        return -log_x - prior.scale.log() - 0.5 * _LOG_2PI - (log_x - prior.loc).square() / (2.0 * prior.scale.square())
    return prior.log_prob(value)


class _RBFLogLikelihood(torch.autograd.Function):
    """log N(y; μ, s·exp(−½ D(x/ℓ)) + diag(σ²)) per batch member, with its gradient in closed form.

    Inputs ``x: B x n x d``, ``ls: B x 1 x d``, ``scale: B``, ``noise: B x n``, ``mean: B x n``,
    ``y: B x n`` (``B`` the batch shape); output ``B``. With ``α = K⁻¹(y − μ)`` and
    ``W = ααᵀ − K⁻¹``, ``∂ℓ/∂θ = ½ tr(W ∂K/∂θ)``: ``∂/∂σ²_i = ½ W_ii``, ``∂/∂s = ½ ΣW∘k``,
    ``∂/∂ℓ_j = (Σ_i u_ij² m_i − u_jᵀ M u_j)/ℓ_j`` with ``u = x/ℓ``, ``M = W∘sk``, ``m = M 1``,
    and ``∂/∂μ = α``. One pass of dense algebra replaces an autograd graph of some forty nodes.
    """

    @staticmethod
    def forward(ctx, x, ls, scale, noise, mean, y):
        n = x.shape[-2]
        u = x / ls
        uc = u - u.mean(-2, keepdim=True)  # centred, as gpytorch's sq_dist
        norm = uc.square().sum(-1, keepdim=True)
        dist = (norm + norm.transpose(-1, -2) - 2.0 * uc @ uc.transpose(-1, -2)).clamp_min_(0.0)
        k = dist.mul_(-0.5).exp_()  # B x n x n, unscaled
        K = k * scale[..., None, None]
        K.diagonal(dim1=-2, dim2=-1).add_(noise)
        L = psd_safe_cholesky(K)
        eye = torch.eye(n, dtype=K.dtype, device=K.device).expand_as(K)
        K_inv = torch.cholesky_solve(eye, L)  # the backward needs K⁻¹ itself; α comes from it
        r = (y - mean).unsqueeze(-1)
        alpha = K_inv @ r  # B x n x 1
        ll = (-0.5 * (r * alpha).sum((-2, -1)) - L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
              - 0.5 * n * _LOG_2PI)
        ctx.save_for_backward(u, ls, scale, k, K_inv, alpha)
        return ll

    @staticmethod
    def backward(ctx, grad):
        u, ls, scale, k, K_inv, alpha = ctx.saved_tensors
        W = alpha @ alpha.transpose(-1, -2) - K_inv  # B x n x n
        W = W * (0.5 * grad)[..., None, None]  # ½ W, weighted by the incoming gradient
        g_ls = g_scale = g_noise = g_mean = None
        if ctx.needs_input_grad[1]:
            M = W * k * scale[..., None, None]
            m = M.sum(-1, keepdim=True)  # B x n x 1
            # ½ Σ_ik 2 W_ik sk_ik (u_ij − u_kj)² / ℓ_j  (the ½ is in W)
            g_ls = 2.0 * ((u.square() * m).sum(-2, keepdim=True)
                          - (u * (M @ u)).sum(-2, keepdim=True)) / ls
        if ctx.needs_input_grad[2]:
            g_scale = (W * k).sum((-2, -1))
        if ctx.needs_input_grad[3]:
            g_noise = W.diagonal(dim1=-2, dim2=-1).clone()
        if ctx.needs_input_grad[4]:
            g_mean = alpha.squeeze(-1) * grad.unsqueeze(-1)
        return None, g_ls, g_scale, g_noise, g_mean, None


def fit(model, *, lean: bool = True) -> bool:
    """Fit ``model``'s hyperparameters with ``fit_gpytorch_mll``; False if BoTorch gives up.

    With ``lean`` (default) a recognised RBF model's loss is :class:`ExactRBFLoss`; the optimiser,
    bounds, options and retries are BoTorch's. A failed fit leaves the values where BoTorch left
    them and logs a warning.
    """
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    if lean:
        loss = ExactRBFLoss.of(model)
        if loss is not None:
            mll.compute_custom_loss = loss  # BoTorch's hook: used by every loss closure it builds
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizationWarning)
        warnings.simplefilter("ignore", InputDataWarning)
        try:
            fit_gpytorch_mll(mll)
            return True
        except ModelFittingError as err:
            log.warning("GP fit failed, keeping the previous hyperparameters: %s", err)
            return False
