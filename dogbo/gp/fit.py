"""Hyperparameter fits of batched exact GPs, with a lean marginal likelihood for RBF kernels.

:func:`fit` runs BoTorch's ``fit_gpytorch_mll`` unchanged: the same parameters, bounds,
L-BFGS-B options, per-member batched optimiser and retries. What changes, for a model it
recognises, is how each loss evaluation is computed. GPyTorch evaluates the exact marginal
likelihood through lazy kernel tensors, linear operators and a ``MultivariateNormal``; for the
small, many-member GPs of a lockstep BO setting (``R`` runs of ``n ≈ 20`` points) that machinery,
not the arithmetic, is the cost, and a fit takes several hundred evaluations. :class:`ExactRBFLoss`
computes the same function,

    −(log N(y; μ, s·exp(−½ D(x/ℓ)) + Σ) + Σ log p(θ)) / n      (one value per batch member)

with a handful of dense tensor operations (``D`` the squared distances, computed as GPyTorch's
``sq_dist`` does, ``Σ`` the likelihood's noise, the priors exactly as
``ExactMarginalLogLikelihood`` adds them) and the gradient of the Gaussian log likelihood in closed
form (:class:`_RBFLogLikelihood`), and hands it to BoTorch through its ``compute_custom_loss``
hook. Values agree with GPyTorch's to rounding (tested), so the fitted hyperparameters are the
ones BoTorch's own path finds. What each piece buys is measured in docs/kernels.md ("Fitting").

Recognised: a ``SingleTaskGP``-like ``ExactGP`` with one batched input tensor
(``batch_shape x n x d``), no input transform, a ``RBFKernel`` or ``ScaleKernel(RBFKernel)`` on all
columns -- or a :class:`~dogbo.gp.kernels.DoGKernel` whose only trainable parameters are its base
``RBFKernel``'s (its features of the training inputs are then fixed during the fit) -- any mean
module, and a ``GaussianLikelihood`` or ``FixedNoiseGaussianLikelihood`` (without learned extra
noise); see :func:`~dogbo.gp.numerics.scaled_rbf`. Anything else is fitted through GPyTorch's own
loss.

Batched models are optimised by :func:`fit_lbfgsb_per_member`: BoTorch's own per-member batched
L-BFGS-B, with a closure that evaluates only the members still running and gives a member whose
factorisation fails NaN on its own (BoTorch's closure gives every member NaN then).
"""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
import torch
from botorch.exceptions.errors import ModelFittingError
from botorch.exceptions.warnings import InputDataWarning, OptimizationWarning
from botorch.fit import fit_gpytorch_mll
from botorch.optim.batched_lbfgs_b import fmin_l_bfgs_b_batched
from botorch.optim.core import OptimizationResult, OptimizationStatus
from botorch.optim.fit import fit_gpytorch_mll_scipy
from botorch.optim.utils import get_parameters_and_bounds
from botorch.optim.utils.numpy_utils import get_per_element_bounds
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.likelihoods import FixedNoiseGaussianLikelihood, GaussianLikelihood
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import LogNormalPrior

from dogbo.gp import numerics
from dogbo.gp.compat import handle_numerical_errors, model_batch_shape

__all__ = ["ExactRBFLoss", "fit", "fit_lbfgsb_per_member"]

log = logging.getLogger("dogbo.gp.fit")

_LOG_2PI = math.log(2.0 * math.pi)


class ExactRBFLoss:
    """The negative exact marginal log likelihood per batch member of an RBF GP, divided by n.

    Call it with no arguments: it reads the model's current hyperparameters and training data
    and returns a ``batch_shape`` tensor with a graph to the hyperparameters. Build it with
    :meth:`of`, which returns None for a model outside the recognised family.
    """

    def __init__(self, model, rbf: RBFKernel, scale: ScaleKernel | None, features=None):
        self.model = model
        self.rbf = rbf
        self.scale = scale
        self.features = features  # a DoG kernel whose (untrained) features the RBF sees, or None
        # the modules and priors do not change during a fit; their values are read on every call
        self._priors = [(module, prior, closure) for _, module, prior, closure, _ in model.named_priors()]

    @classmethod
    def of(cls, model) -> ExactRBFLoss | None:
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
        found = numerics.scaled_rbf(kernel, features=True)
        if found is None or (found.features is not None and not _only_base_kernel_trained(found.features)):
            return None
        kernel, scale, features = found
        if type(lik) is GaussianLikelihood:
            pass
        elif type(lik) is FixedNoiseGaussianLikelihood:
            if lik.second_noise_covar is not None:
                return None
        else:
            return None
        X = inputs[0]
        if X.ndim < 2:
            return None
        width = X.shape[-1] if features is None else features.num_features
        if kernel.ard_num_dims not in (None, width):
            return None
        return cls(model, kernel, scale, features)

    def _noise(self, n: int) -> torch.Tensor:
        """The likelihood's noise variances, ``batch_shape x n``."""
        lik = self.model.likelihood
        if type(lik) is GaussianLikelihood:
            return lik.noise.expand(*lik.noise.shape[:-1], n)  # batch_shape x 1 -> x n
        return lik.noise  # fixed: batch_shape x n

    def __call__(self, index: torch.Tensor | None = None, **_: object) -> torch.Tensor:
        """The loss per batch member (``batch_shape``), or of the members ``index`` (a long
        tensor into the flattened batch) only: ``len(index)`` values."""
        model = self.model
        X = model.train_inputs[0]  # batch_shape x n x d
        y = model.train_targets  # batch_shape x n
        n, d = X.shape[-2:]
        mean = model.mean_module(X)
        if self.features is not None:  # the RBF acts on φ(X), which no hyperparameter changes
            X = self.features.features(X).detach()
            d = X.shape[-1]
        batch = torch.broadcast_shapes(X.shape[:-2], self.rbf.batch_shape, mean.shape[:-1])
        X = X.expand(*batch, n, d)
        ls = self.rbf.lengthscale.expand(*batch, 1, d)
        if self.scale is not None:
            scale = self.scale.outputscale.expand(batch)
        else:
            scale = torch.ones(batch, dtype=X.dtype, device=X.device)
        noise = self._noise(n).expand(*batch, n)
        mean = mean.expand(*batch, n)
        y = y.expand(*batch, n)
        if index is not None:  # only these members: flatten the batch and select
            X, ls, noise, mean, y = (t.reshape(-1, *t.shape[len(batch) :])[index] for t in (X, ls, noise, mean, y))
            scale = scale.reshape(-1)[index]
        ll = _RBFLogLikelihood.apply(X, ls, scale, noise, mean, y)
        # the priors, as ExactMarginalLogLikelihood adds them: summed per batch member
        for module, prior, closure in self._priors:
            term = _log_prior(prior, closure(module))
            nb = len(batch)
            term = term.reshape(*term.shape[:nb], -1).sum(-1)
            if index is not None:
                term = term.expand(batch).reshape(-1)[index]
            ll = ll + term
        return -ll / n


def _only_base_kernel_trained(kernel) -> bool:
    """Whether a feature kernel's (:func:`~dogbo.gp.numerics.is_feature_kernel`) only trainable
    parameters are its base kernel's: its features then stay fixed while the hyperparameters are
    fitted."""
    own = {id(p) for p in kernel.base_kernel.parameters()}
    return all(id(p) in own for p in kernel.parameters())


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
        ll, saved = _rbf_log_likelihood(x, ls, scale, noise, mean, y)
        ctx.save_for_backward(*saved)
        return ll

    @staticmethod
    def backward(ctx, grad):
        need = ctx.needs_input_grad
        g_ls, g_scale, g_noise, g_mean = _rbf_log_likelihood_grads(
            ctx.saved_tensors, grad, need[1], need[2], need[3], need[4]
        )
        return None, g_ls, g_scale, g_noise, g_mean, None


def _rbf_log_likelihood(x, ls, scale, noise, mean, y):
    """The value of :class:`_RBFLogLikelihood` (``B``) and what its gradient needs."""
    n = x.shape[-2]
    u = x / ls
    uc = u - u.mean(-2, keepdim=True)  # centred, as gpytorch's sq_dist
    norm = uc.square().sum(-1, keepdim=True)
    dist = (norm + norm.transpose(-1, -2) - 2.0 * uc @ uc.transpose(-1, -2)).clamp_min_(0.0)
    k = dist.mul_(-0.5).exp_()  # B x n x n, unscaled
    K = k * scale[..., None, None]
    K.diagonal(dim1=-2, dim2=-1).add_(noise)
    L, failed, _ = numerics.psd_cholesky(K, isolate=True)  # a failing member alone gets NaN
    eye = torch.eye(n, dtype=K.dtype, device=K.device).expand_as(K)
    K_inv = torch.cholesky_solve(eye, L)  # the backward needs K⁻¹ itself; α comes from it
    r = (y - mean).unsqueeze(-1)
    if failed is not None:  # those members' values are NaN and their gradients zero
        K_inv = K_inv.masked_fill(failed[..., None, None], 0.0)
        r = r.masked_fill(failed[..., None, None], 0.0)
    alpha = K_inv @ r  # B x n x 1
    ll = -0.5 * (r * alpha).sum((-2, -1)) - L.diagonal(dim1=-2, dim2=-1).log().sum(-1) - 0.5 * n * _LOG_2PI
    if failed is not None:
        ll = ll.masked_fill(failed, float("nan"))
    return ll, (u, ls, scale, k, K_inv, alpha)


def _rbf_log_likelihood_grads(saved, grad, want_ls=True, want_scale=True, want_noise=True, want_mean=True):
    """Gradients of :func:`_rbf_log_likelihood` times ``grad`` (``B``): with respect to ``ls``
    (``B x 1 x d``), ``scale`` (``B``), ``noise`` (``B x n``) and ``mean`` (``B x n``); None where
    not wanted."""
    u, ls, scale, k, K_inv, alpha = saved
    W = alpha @ alpha.transpose(-1, -2) - K_inv  # B x n x n
    W = W * (0.5 * grad)[..., None, None]  # ½ W, weighted by the incoming gradient
    g_ls = g_scale = g_noise = g_mean = None
    if want_ls:
        M = W * k * scale[..., None, None]
        m = M.sum(-1, keepdim=True)  # B x n x 1
        # ½ Σ_ik 2 W_ik sk_ik (u_ij − u_kj)² / ℓ_j  (the ½ is in W)
        g_ls = 2.0 * ((u.square() * m).sum(-2, keepdim=True) - (u * (M @ u)).sum(-2, keepdim=True)) / ls
    if want_scale:
        g_scale = (W * k).sum((-2, -1))
    if want_noise:
        g_noise = W.diagonal(dim1=-2, dim2=-1).clone()
    if want_mean:
        g_mean = alpha.squeeze(-1) * grad.unsqueeze(-1)
    return g_ls, g_scale, g_noise, g_mean


class _MemberClosure:
    """Loss and gradient of the active members of a batched model, for BoTorch's batched L-BFGS-B.

    ``fmin_l_bfgs_b_batched`` runs one L-BFGS-B per batch member and, as members converge, asks
    only for the rest (``batch_indices``). BoTorch's own closure still evaluates every member and
    drops the converged ones; this one evaluates :class:`ExactRBFLoss` on the active members
    only. Members are computed independently either way, so the iterates are the same.
    """

    def __init__(self, loss: ExactRBFLoss, parameters: dict, nbatch: int):
        self.loss = loss
        self.parameters = parameters
        self.nbatch = nbatch
        self.sizes = {name: p.numel() // nbatch for name, p in parameters.items()}

    @property
    def state(self) -> np.ndarray:
        """All members' parameters, ``nbatch x per_member`` (float64)."""
        return np.concatenate(
            [p.detach().reshape(self.nbatch, -1).cpu().double().numpy() for p in self.parameters.values()], axis=1
        )

    @state.setter
    def state(self, state: np.ndarray) -> None:
        self._write(state, None)

    def _write(self, state: np.ndarray, index: torch.Tensor | None) -> None:
        with torch.no_grad():
            col = 0
            for name, p in self.parameters.items():
                size = self.sizes[name]
                vals = torch.as_tensor(state[:, col : col + size], dtype=p.dtype, device=p.device)
                view = p.view(self.nbatch, size)
                if index is None:
                    view.copy_(vals)
                else:
                    view[index] = vals
                col += size

    def __call__(self, state: np.ndarray, batch_indices=None) -> tuple[np.ndarray, np.ndarray]:
        if batch_indices is None:
            batch_indices = np.arange(self.nbatch)
        index = torch.as_tensor(np.asarray(batch_indices), dtype=torch.long)
        self._write(state, index)
        for p in self.parameters.values():
            p.grad = None
        try:
            values = self.loss(index=index)
            values.sum().backward()
        except RuntimeError as err:  # as BoTorch's closure (a failed factorisation of one member
            # does not get here: the loss gives that member NaN, see numerics.psd_cholesky)
            value, _ = handle_numerical_errors(err, x=state.ravel())
            return np.full(len(index), float(value)), np.zeros_like(state)
        grads = [
            (
                p.grad.reshape(self.nbatch, -1)[index]
                if p.grad is not None
                else torch.zeros(len(index), self.sizes[name], dtype=p.dtype)
            )
            for name, p in self.parameters.items()
        ]
        values = values.detach().cpu().double().numpy()
        grads = torch.cat(grads, dim=1).detach().cpu().double().numpy()
        grads[~np.isfinite(values)] = 0.0
        return values, grads


_LBFGSB_OPTIONS = {"maxiter", "maxcor", "ftol", "pgtol", "maxls", "factr"}


def _per_member_parameters(mll) -> tuple[dict, dict, torch.Size] | None:
    """The trainable parameters and bounds if every one has the model's batch as leading shape."""
    batch = model_batch_shape(mll.model)
    if batch.numel() <= 1:
        return None
    params, bounds = get_parameters_and_bounds(mll)
    params = {name: p for name, p in params.items() if p.requires_grad}
    if not params or any(p.shape[: len(batch)] != batch or not p.is_contiguous() for p in params.values()):
        return None
    return params, bounds, batch


def fit_lbfgsb_per_member(mll, closure=None, options: dict | None = None, **_: object) -> OptimizationResult:
    """An optimizer for ``fit_gpytorch_mll``: BoTorch's batched per-member L-BFGS-B
    (``fmin_l_bfgs_b_batched``, the same as its default for batched models, with the same
    bounds and options) whose closure evaluates only the members still running.

    Used by :func:`fit` for batched models :class:`ExactRBFLoss` computes; any other model (or a
    given ``closure``) goes to BoTorch's ``fit_gpytorch_mll_scipy`` unchanged.
    """
    loss = getattr(mll, "compute_custom_loss", None)
    found = _per_member_parameters(mll) if isinstance(loss, ExactRBFLoss) and closure is None else None
    if found is None:
        return fit_gpytorch_mll_scipy(mll, closure=closure, options=options)
    params, bounds, batch = found
    nbatch = batch.numel()
    member = _MemberClosure(loss, params, nbatch)
    kwargs = {}
    for key, value in (options or {}).items():
        key = "pgtol" if key == "gtol" else key
        if key not in _LBFGSB_OPTIONS:
            raise ValueError(f"unknown L-BFGS-B option {key!r}; allowed: {sorted(_LBFGSB_OPTIONS | {'gtol'})}")
        kwargs[key] = value
    xs, fs, results = fmin_l_bfgs_b_batched(
        func=member,
        x0=member.state,
        bounds=get_per_element_bounds(params, bounds, batch),
        pass_batch_indices=True,
        **kwargs,
    )
    member.state = xs
    if all(r.get("success", False) for r in results):
        status = OptimizationStatus.SUCCESS
    elif any(r.get("warnflag", 0) == 1 for r in results):
        status = OptimizationStatus.STOPPED
    else:
        status = OptimizationStatus.FAILURE
    return OptimizationResult(
        fval=float(np.sum(fs)),
        step=max(r.get("nit", 0) for r in results),
        status=status,
        message=f"Batched L-BFGS-B: {sum(r.get('success', False) for r in results)}/{len(results)} members converged.",
    )


def fit(model, *, lean: bool = True) -> bool:
    """Fit ``model``'s hyperparameters with ``fit_gpytorch_mll``; False if BoTorch gives up.

    With ``lean`` (default) a recognised RBF model's loss is :class:`ExactRBFLoss`, and a batched
    one is optimised by :func:`fit_lbfgsb_per_member`; the optimiser, bounds, options and retries
    are BoTorch's (``lean=False``: GPyTorch's own loss, for side-by-side checks). A failed fit
    leaves the values where BoTorch left them and logs a warning.
    """
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    kwargs = {}
    if lean:
        loss = ExactRBFLoss.of(model)
        if loss is not None:
            mll.compute_custom_loss = loss  # BoTorch's hook: used by every loss closure it builds
            kwargs["optimizer"] = fit_lbfgsb_per_member
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizationWarning)
        warnings.simplefilter("ignore", InputDataWarning)
        try:
            fit_gpytorch_mll(mll, **kwargs)
            return True
        except ModelFittingError as err:
            log.warning("GP fit failed, keeping the previous hyperparameters: %s", err)
            return False
