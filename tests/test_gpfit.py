"""The lean marginal likelihood of dogbo.gpfit against GPyTorch's own, and the fits it gives."""

from __future__ import annotations

import warnings

import pytest
import torch
from botorch.exceptions.warnings import InputDataWarning
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.optim.closures import get_loss_closure
from gpytorch.kernels import MaternKernel, RBFKernel, ScaleKernel
from gpytorch.means import ZeroMean
from gpytorch.mlls import ExactMarginalLogLikelihood

from dogbo import gpfit


def _data(batch=(6,), n=12, d=4, m=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(*batch, n, d, generator=g, dtype=torch.float64)
    Y = torch.sin(4 * X[..., :1]) + 0.5 * X[..., 1:2] ** 2 + 0.05 * torch.randn(*batch, n, m, generator=g, dtype=torch.float64)
    return X, Y, g


def _models():
    """Models of every recognised shape: name -> builder(X, Y)."""
    def se(X, Y):
        return SingleTaskGP(X, Y, outcome_transform=None)

    def scaled(X, Y):
        b = X.shape[:-2]
        return SingleTaskGP(X, Y, covar_module=ScaleKernel(RBFKernel(ard_num_dims=X.shape[-1], batch_shape=b), batch_shape=b),
                            mean_module=ZeroMean(), outcome_transform=None)

    def fixed_noise_two_outputs(X, Y):  # the mismatch GP's shape: Standardize, known noise, m = 2
        Y2 = torch.cat([Y, Y.square()], dim=-1)
        return SingleTaskGP(X, Y2, train_Yvar=torch.full_like(Y2, 1e-3),
                            outcome_transform=Standardize(m=2, batch_shape=X.shape[:-2]))

    return {"se": se, "scaled_zero_mean": scaled, "fixed_noise_two_outputs": fixed_noise_two_outputs}


def _perturb(model, g):
    """Move every hyperparameter off its initial value, so the comparison is not at a special point."""
    with torch.no_grad():
        for _, p in model.named_parameters():
            p.add_(0.3 * torch.rand(p.shape, generator=g, dtype=p.dtype))


def _value_and_grads(model, forward):
    model.zero_grad()
    value = forward()
    value.sum().backward()
    return value.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("name", list(_models()))
@pytest.mark.parametrize("batch", [(), (5,)])
def test_lean_loss_equals_gpytorchs_value_and_gradient(name, batch):
    X, Y, g = _data(batch=batch)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputDataWarning)
        model = _models()[name](X, Y)
    _perturb(model, g)
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    mll.train()
    lean = gpfit.ExactRBFLoss.of(model)
    assert lean is not None
    v_ref, g_ref = _value_and_grads(model, get_loss_closure(mll))
    v, grads = _value_and_grads(model, lean)
    torch.testing.assert_close(v, v_ref, rtol=1e-10, atol=1e-12)
    assert grads.keys() == g_ref.keys() and grads
    for key in g_ref:
        torch.testing.assert_close(grads[key], g_ref[key], rtol=1e-8, atol=1e-10, msg=key)


@pytest.mark.parametrize("seed", [3, 5])
def test_fit_through_the_lean_loss_finds_botorchs_optimum(seed):
    """The same function and optimiser: an optimum of GPyTorch's own objective, as good as BoTorch's.

    Rounding-level differences in the loss can end L-BFGS-B a little elsewhere on a flat
    optimum, so the fits are compared by what they achieve, not bit for bit.
    """
    X, Y, _ = _data(batch=(8,), n=15, d=6, seed=seed)
    mll_of, grad_of = {}, {}
    for lean in (True, False):
        model = SingleTaskGP(X, Y, outcome_transform=None)
        assert gpfit.fit(model, lean=lean)
        assert not torch.allclose(model.covar_module.lengthscale,
                                  SingleTaskGP(X, Y, outcome_transform=None).covar_module.lengthscale)  # it moved
        mll = ExactMarginalLogLikelihood(model.likelihood, model)
        model.train()
        model.zero_grad()
        loss = get_loss_closure(mll)()  # GPyTorch's objective, not the lean one
        loss.sum().backward()
        mll_of[lean] = -loss.detach()
        grad_of[lean] = max(p.grad.abs().max().item() for p in model.parameters())
    assert grad_of[True] < 0.05 and grad_of[False] < 0.05  # both at a stationary point of the same function
    gap = mll_of[True] - mll_of[False]  # per member, per point
    assert gap.abs().max() < 5e-3
    assert gap.mean() > -1e-3  # not systematically worse


def test_models_outside_the_family_use_gpytorchs_loss():
    X, Y, _ = _data()
    matern = SingleTaskGP(X, Y, covar_module=MaternKernel(ard_num_dims=4, batch_shape=X.shape[:-2]), outcome_transform=None)
    assert gpfit.ExactRBFLoss.of(matern) is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputDataWarning)
        normalized = SingleTaskGP(X, Y, input_transform=Normalize(d=4), outcome_transform=None)
    assert gpfit.ExactRBFLoss.of(normalized) is None
    assert gpfit.fit(matern)  # still fitted, through GPyTorch's own loss
