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
columns -- or a :class:`~dogbo.gp.kernels.DoGKernel` whose only trainable parameters are its base
``RBFKernel``'s (its features of the training inputs are then fixed during the fit) -- any mean
module, and a ``GaussianLikelihood`` or ``FixedNoiseGaussianLikelihood`` (without learned extra
noise). Anything else is fitted through GPyTorch's own loss.

Batched models are optimised by :func:`fit_lbfgsb_per_member`: BoTorch's own per-member batched
L-BFGS-B, with a closure that evaluates only the members still running and gives a member whose
factorisation fails NaN on its own (BoTorch's closure gives every member NaN then). For the usual
parameters (RBF lengthscales, outputscale, noise and constant mean under softplus constraints,
log-normal priors) that closure skips autograd: :class:`_ClosedFormLoss` runs the operations
autograd would run backwards, on tensors of the same shapes, so the gradients are the same bits.
"""

from __future__ import annotations

import functools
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
from gpytorch.constraints import GreaterThan, Positive
from gpytorch.likelihoods import FixedNoiseGaussianLikelihood, GaussianLikelihood
from gpytorch.means import ConstantMean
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
            X, ls, noise, mean, y = (t.reshape(-1, *t.shape[len(batch):])[index] for t in (X, ls, noise, mean, y))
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
        g_ls, g_scale, g_noise, g_mean = _rbf_log_likelihood_grads(ctx.saved_tensors, grad, need[1], need[2], need[3], need[4])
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
    ll = (-0.5 * (r * alpha).sum((-2, -1)) - L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
          - 0.5 * n * _LOG_2PI)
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
        g_ls = 2.0 * ((u.square() * m).sum(-2, keepdim=True)
                      - (u * (M @ u)).sum(-2, keepdim=True)) / ls
    if want_scale:
        g_scale = (W * k).sum((-2, -1))
    if want_noise:
        g_noise = W.diagonal(dim1=-2, dim2=-1).clone()
    if want_mean:
        g_mean = alpha.squeeze(-1) * grad.unsqueeze(-1)
    return g_ls, g_scale, g_noise, g_mean


def _constraint_backward(constraint):
    """``(transform, backward)`` of a parameter constraint: ``raw -> value`` and
    ``(grad, raw) -> grad of raw``, the operations autograd runs (so gradients agree bit for bit);
    None unless it is one of GPyTorch's softplus ``GreaterThan`` / ``Positive`` (or absent)."""
    identity = (lambda raw: raw, lambda grad, raw: grad)
    if constraint is None:
        return identity
    if type(constraint) not in (GreaterThan, Positive):
        return None
    if not constraint.enforced:
        return identity
    t = constraint._transform
    if not (isinstance(t, torch.nn.Softplus) and t.beta == 1 and t.threshold == 20):
        return None
    return constraint.transform, lambda grad, raw: torch.ops.aten.softplus_backward(grad, raw, 1, 20)


def _log_normal_prior_backward(prior, value: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """d/d value of :func:`_log_prior` for a log-normal prior, times ``grad``: the operations
    autograd runs backwards through it, in its order."""
    log_x = value.log()
    g_sq = -grad / (2.0 * prior.scale.square())  # through − (log x − μ)² / 2σ²
    g_log = -grad + g_sq * (2.0 * (log_x - prior.loc))  # − log x, and the square
    return g_log.div(value)


class _ClosedFormLoss:
    """:class:`ExactRBFLoss` and its gradient with respect to the raw parameters, in closed form,
    for members of a batched model: no autograd graph.

    For the small GPs of a lockstep setting the autograd engine and the gradient bookkeeping cost
    more than the algebra. This runs the operations autograd would run backwards (torch's own
    ``softplus_backward``, the log-normal prior's backward in autograd's order, the sums over
    expanded dimensions) on tensors of the same shapes, so value and gradient are the same bits
    (tested), 1.2-1.5x faster per evaluation. Built by :meth:`of` for models whose trainable
    parameters are the RBF lengthscales, an outputscale, a homoskedastic noise and a constant
    mean, under softplus (or unenforced) constraints, with log-normal priors; None otherwise.
    """

    def __init__(self, loss: ExactRBFLoss, layout: dict, order: list, priors: list):
        self.loss = loss
        self.layout = layout  # role -> (raw parameter, its value (a callable), backward)
        self.order = order  # roles in the order of the optimiser's state columns
        self.priors = priors  # (role, LogNormalPrior), in the order the loss adds them
        # what no hyperparameter changes, per member (flattened batch): inputs (or their fixed
        # features), targets, and the mean and noise unless they are trained
        model = loss.model
        with torch.no_grad():
            X = model.train_inputs[0]
            n = X.shape[-2]
            mean = None if "constant" in layout else model.mean_module(X)
            noise = None if "noise" in layout else loss._noise(n)
            if loss.features is not None:
                X = loss.features.features(X)
            d = X.shape[-1]
            batch = torch.broadcast_shapes(X.shape[:-2], loss.rbf.batch_shape)
            self.batch, self.n, self.d = batch, n, d

            def flat(t: torch.Tensor | None, *shape: int) -> torch.Tensor | None:
                return None if t is None else t.expand(*batch, *shape).reshape(-1, *shape)

            self.X, self.y = flat(X, n, d), flat(model.train_targets, n)
            self.mean, self.noise = flat(mean, n), flat(noise, n)

    @classmethod
    def of(cls, loss: ExactRBFLoss, parameters: dict) -> "_ClosedFormLoss | None":
        model, rbf, scale = loss.model, loss.rbf, loss.scale
        lik, mean = model.likelihood, model.mean_module
        # role -> (module, raw parameter name, value, prior attribute)
        known = {"lengthscale": (rbf, "raw_lengthscale", lambda: rbf.lengthscale, "lengthscale_prior")}
        if scale is not None:
            known["outputscale"] = (scale, "raw_outputscale", lambda: scale.outputscale, "outputscale_prior")
        if type(lik) is GaussianLikelihood:
            known["noise"] = (lik.noise_covar, "raw_noise", lambda: lik.noise, "noise_prior")
        if type(mean) is ConstantMean:
            known["constant"] = (mean, "raw_constant", lambda: mean.constant, "mean_prior")
        by_id = {id(getattr(module, raw)): role for role, (module, raw, _, _) in known.items()}
        layout, order = {}, []
        for p in parameters.values():
            role = by_id.get(id(p))
            if role is None:
                return None
            module, raw, value, _ = known[role]
            backward = _constraint_backward(getattr(module, raw + "_constraint", None))
            if backward is None:
                return None
            layout[role] = (p, value, backward[1])
            order.append(role)
        if "lengthscale" not in layout:
            return None
        priors = []
        for module, prior, _ in loss._priors:
            role = next((r for r, (owner, _, _, attr) in known.items()
                         if owner is module and getattr(owner, attr, None) is prior), None)
            if role not in layout or type(prior) is not LogNormalPrior:
                return None  # e.g. a prior on a fixed parameter: left to the general path
            priors.append((role, prior))
        return cls(loss, layout, order, priors)

    def __call__(self, index: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Loss values (``k``) and gradients with respect to the raw parameters (``k x P``, in
        the layout's order) of the members ``index`` (into the flattened batch), at the values
        the parameters hold. Every step is the operation autograd would run, on tensors of the
        same shapes, so values and gradients equal the autograd path's bit for bit (tested)."""
        batch, n, d = self.batch, self.n, self.d
        with torch.no_grad():
            nbatch, k = batch.numel(), len(index)

            def members(t: torch.Tensor, *shape: int) -> torch.Tensor:  # batch x shape -> k x shape
                return t.expand(*batch, *shape).reshape(-1, *shape)[index]

            def spread(g: torch.Tensor, *shape: int) -> torch.Tensor:  # k x shape -> nbatch x shape
                full = g.new_zeros(nbatch, *shape)
                full[index] = g
                return full

            values = {role: value() for role, (_, value, _) in self.layout.items()}
            ls = values["lengthscale"].expand(*batch, 1, d)
            scale = members(values["outputscale"]) if "outputscale" in values else self.y.new_ones(k)
            noise = members(values["noise"], n) if self.noise is None else self.noise[index]
            mean = members(values["constant"].unsqueeze(-1), n) if self.mean is None else self.mean[index]
            ll, saved = _rbf_log_likelihood(self.X[index], members(ls, 1, d), scale, noise, mean, self.y[index])
            for role, prior in self.priors:  # as ExactRBFLoss adds them: the same value
                term = _log_prior(prior, values[role])
                ll = ll + term.reshape(*batch, -1).sum(-1).reshape(-1)[index]
            value = -ll / n
            # backwards from value.sum(), as autograd runs it: d value / d ll = −(1/n)
            g = torch.full_like(ll, -(1.0 / n))
            g_ls, g_scale, g_noise, g_mean = _rbf_log_likelihood_grads(saved, g)
            # each through the broadcasts of the forward (sums, where a value was expanded)
            grads = {"lengthscale": lambda: spread(g_ls, 1, d).reshape(ls.shape),
                     "outputscale": lambda: spread(g_scale).reshape(batch),
                     "noise": lambda: spread(g_noise, n).reshape(*batch, n),
                     "constant": lambda: spread(g_mean, n).reshape(*batch, n).sum_to_size(*batch, 1).squeeze(-1)}
            out = {}
            for role, (raw, _, backward) in self.layout.items():
                out[role] = backward(grads[role]().sum_to_size(values[role].shape), raw)
            g_term = spread(g).reshape(batch)
            for role, prior in self.priors:  # the prior's own copy of the value: a second path to raw
                v = values[role]
                g_v = g_term.reshape(*batch, 1).expand(*batch, v.numel() // nbatch).reshape(v.shape)
                raw, _, backward = self.layout[role]
                out[role] = out[role] + backward(_log_normal_prior_backward(prior, v, g_v), raw)
            grad = torch.cat([out[role].reshape(nbatch, -1)[index] for role in self.order], dim=1)
            return value.cpu().double().numpy(), grad.cpu().double().numpy()


class _MemberClosure:
    """Loss and gradient of the active members of a batched model, for BoTorch's batched L-BFGS-B.

    ``fmin_l_bfgs_b_batched`` runs one L-BFGS-B per batch member and, as members converge, asks
    only for the rest (``batch_indices``). BoTorch's own closure still evaluates every member and
    drops the converged ones; this one evaluates :class:`ExactRBFLoss` on the active members
    only. Members are computed independently either way, so the iterates are the same.
    """

    def __init__(self, loss: ExactRBFLoss, parameters: dict, nbatch: int, closed_form: bool = True):
        self.loss = loss
        self.parameters = parameters
        self.nbatch = nbatch
        self.sizes = {name: p.numel() // nbatch for name, p in parameters.items()}
        self.closed_form = _ClosedFormLoss.of(loss, parameters) if closed_form else None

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
                vals = torch.as_tensor(state[:, col:col + size], dtype=p.dtype, device=p.device)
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
        if self.closed_form is not None:
            values, grads = self.closed_form(index)
            grads[~np.isfinite(values)] = 0.0
            return values, grads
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
            (p.grad.reshape(self.nbatch, -1)[index] if p.grad is not None
             else torch.zeros(len(index), self.sizes[name], dtype=p.dtype))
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
    if not params or any(p.shape[:len(batch)] != batch or not p.is_contiguous() for p in params.values()):
        return None
    return params, bounds, batch


def fit_lbfgsb_per_member(
    mll, closure=None, options: dict | None = None, closed_form: bool = True, **_: object
) -> OptimizationResult:
    """An optimizer for ``fit_gpytorch_mll``: BoTorch's batched per-member L-BFGS-B
    (``fmin_l_bfgs_b_batched``, the same as its default for batched models, with the same
    bounds and options) whose closure evaluates only the members still running. With
    ``closed_form`` (default) the loss and its gradient come in closed form where the model
    allows (:class:`_ClosedFormLoss`; identical to the autograd path's, 1.2-1.5x faster),
    else through autograd.

    Used by :func:`fit` for batched models :class:`ExactRBFLoss` computes; any other model (or a
    given ``closure``) goes to BoTorch's ``fit_gpytorch_mll_scipy`` unchanged.
    """
    loss = getattr(mll, "compute_custom_loss", None)
    found = _per_member_parameters(mll) if isinstance(loss, ExactRBFLoss) and closure is None else None
    if found is None:
        return fit_gpytorch_mll_scipy(mll, closure=closure, options=options)
    params, bounds, batch = found
    nbatch = batch.numel()
    member = _MemberClosure(loss, params, nbatch, closed_form=closed_form)
    kwargs = {}
    for key, value in (options or {}).items():
        key = "pgtol" if key == "gtol" else key
        if key not in _LBFGSB_OPTIONS:
            raise ValueError(f"unknown L-BFGS-B option {key!r}; allowed: {sorted(_LBFGSB_OPTIONS | {'gtol'})}")
        kwargs[key] = value
    xs, fs, results = fmin_l_bfgs_b_batched(
        func=member, x0=member.state, bounds=get_per_element_bounds(params, bounds, batch),
        pass_batch_indices=True, **kwargs,
    )
    member.state = xs
    if all(r.get("success", False) for r in results):
        status = OptimizationStatus.SUCCESS
    elif any(r.get("warnflag", 0) == 1 for r in results):
        status = OptimizationStatus.STOPPED
    else:
        status = OptimizationStatus.FAILURE
    return OptimizationResult(
        fval=float(np.sum(fs)), step=max(r.get("nit", 0) for r in results), status=status,
        message=f"Batched L-BFGS-B: {sum(r.get('success', False) for r in results)}/{len(results)} members converged.",
    )


def fit(model, *, lean: bool = True, closed_form: bool = True) -> bool:
    """Fit ``model``'s hyperparameters with ``fit_gpytorch_mll``; False if BoTorch gives up.

    With ``lean`` (default) a recognised RBF model's loss is :class:`ExactRBFLoss`, and a batched
    one is optimised by :func:`fit_lbfgsb_per_member`; the optimiser, bounds, options and retries
    are BoTorch's; ``closed_form=False`` takes its gradients through autograd instead of in closed
    form (the same numbers, slower: for side-by-side benchmarks). A failed fit leaves the values
    where BoTorch left them and logs a warning.
    """
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    kwargs = {}
    if lean:
        loss = ExactRBFLoss.of(model)
        if loss is not None:
            mll.compute_custom_loss = loss  # BoTorch's hook: used by every loss closure it builds
            kwargs["optimizer"] = (fit_lbfgsb_per_member if closed_form
                                   else functools.partial(fit_lbfgsb_per_member, closed_form=False))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizationWarning)
        warnings.simplefilter("ignore", InputDataWarning)
        try:
            fit_gpytorch_mll(mll, **kwargs)
            return True
        except ModelFittingError as err:
            log.warning("GP fit failed, keeping the previous hyperparameters: %s", err)
            return False
