"""The lean marginal likelihood of dogbo.gp.fit against GPyTorch's own, and the fits it gives."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from botorch.exceptions.warnings import InputDataWarning
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.optim.closures import get_loss_closure
from gpytorch.kernels import MaternKernel, RBFKernel, ScaleKernel
from gpytorch.means import ZeroMean
from gpytorch.mlls import ExactMarginalLogLikelihood

from dogbo import AdjustedDoGKernel, DoGKernel
from dogbo.gp import fit as gpfit
from dogbo.gp import numerics
from dogbo.gp.features import as_feature_map


def _data(batch=(6,), n=12, d=4, m=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(*batch, n, d, generator=g, dtype=torch.float64)
    Y = (
        torch.sin(4 * X[..., :1])
        + 0.5 * X[..., 1:2] ** 2
        + 0.05 * torch.randn(*batch, n, m, generator=g, dtype=torch.float64)
    )
    return X, Y, g


def _models():
    """Models of every recognised shape: name -> builder(X, Y)."""

    def se(X, Y):
        return SingleTaskGP(X, Y, outcome_transform=None)

    def scaled(X, Y):
        b = X.shape[:-2]
        return SingleTaskGP(
            X,
            Y,
            covar_module=ScaleKernel(RBFKernel(ard_num_dims=X.shape[-1], batch_shape=b), batch_shape=b),
            mean_module=ZeroMean(),
            outcome_transform=None,
        )

    def fixed_noise_two_outputs(X, Y):  # the mismatch GP's shape: Standardize, known noise, m = 2
        Y2 = torch.cat([Y, Y.square()], dim=-1)
        return SingleTaskGP(
            X, Y2, train_Yvar=torch.full_like(Y2, 1e-3), outcome_transform=Standardize(m=2, batch_shape=X.shape[:-2])
        )

    def dog(X, Y):  # an RBF on fixed features of x
        b = X.shape[:-2]
        return SingleTaskGP(
            X, Y, covar_module=ScaleKernel(DoGKernel(_PHI, batch_shape=b), batch_shape=b), outcome_transform=None
        )

    def adjusted_dog(X, Y):  # features [φ, ḡ], ḡ the mean of a per-member mismatch GP
        b = X.shape[:-2]
        kernel = AdjustedDoGKernel(_PHI, batch_shape=b)
        kernel.update_mismatch(X[..., :6, :], 3 * _PHI(X[..., :6, :]) + 0.2)
        return SingleTaskGP(X, Y, covar_module=ScaleKernel(kernel, batch_shape=b), outcome_transform=None)

    return {
        "se": se,
        "scaled_zero_mean": scaled,
        "fixed_noise_two_outputs": fixed_noise_two_outputs,
        "dog": dog,
        "adjusted_dog": adjusted_dog,
    }


_PHI = as_feature_map(lambda x: torch.stack([torch.sin(3 * x[..., 0]) + x[..., 1], x[..., 2].square()], -1), 2)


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
        assert not torch.allclose(
            model.covar_module.lengthscale, SingleTaskGP(X, Y, outcome_transform=None).covar_module.lengthscale
        )  # it moved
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


@pytest.mark.parametrize("name", ["se", "dog", "adjusted_dog"])
def test_per_member_optimizer_gives_botorchs_iterates(name, monkeypatch):
    """Evaluating only the members still running changes no member's computation: the fitted
    hyperparameters are BoTorch's own batched L-BFGS-B result, to rounding (on data where no
    member's factorisation fails; where one does, BoTorch's closure gives every member NaN and
    this one only the failing member, so the paths part)."""
    X, Y, _ = _data(batch=(7,), n=14, d=5, seed=12)
    isolated = []  # members whose factorisation failed, at any evaluation
    psd_cholesky = numerics.psd_cholesky

    def recording(K, **kwargs):
        factor = psd_cholesky(K, **kwargs)
        if factor.failed is not None:
            isolated.append(factor.failed)
        return factor

    monkeypatch.setattr(numerics, "psd_cholesky", recording)
    fitted = {}
    for optimizer in ("botorch", "per_member"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", InputDataWarning)
            model = _models()[name](X, Y)
        mll = ExactMarginalLogLikelihood(model.likelihood, model)
        mll.compute_custom_loss = gpfit.ExactRBFLoss.of(model)
        kwargs = {"optimizer": gpfit.fit_lbfgsb_per_member} if optimizer == "per_member" else {}
        fit_gpytorch_mll(mll, **kwargs)
        fitted[optimizer] = {n: p.detach().clone() for n, p in model.named_parameters()}
    assert not isolated  # the premise: no failing member on this data
    start = dict(_models()[name](X, Y).named_parameters())
    assert any(not torch.allclose(fitted["botorch"][n], start[n]) for n in start)  # it moved
    for n, value in fitted["botorch"].items():
        torch.testing.assert_close(fitted["per_member"][n], value, rtol=1e-9, atol=1e-11, msg=n)


def test_models_with_other_priors_and_constraints_are_fitted():
    from gpytorch.constraints import Interval
    from gpytorch.priors import GammaPrior

    X, Y, _ = _data(batch=(4,))
    gamma = SingleTaskGP(
        X,
        Y,
        covar_module=RBFKernel(ard_num_dims=4, batch_shape=X.shape[:-2], lengthscale_prior=GammaPrior(3.0, 6.0)),
        outcome_transform=None,
    )
    interval = SingleTaskGP(
        X,
        Y,
        covar_module=RBFKernel(ard_num_dims=4, batch_shape=X.shape[:-2], lengthscale_constraint=Interval(0.01, 10.0)),
        outcome_transform=None,
    )
    for model in (gamma, interval):
        assert gpfit.ExactRBFLoss.of(model) is not None
        assert gpfit.fit(model)


def test_dog_kernel_with_a_trained_feature_map_uses_gpytorchs_loss():
    class Learned(torch.nn.Module):  # a feature map with its own trainable weights
        num_features = 1

        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(4, dtype=torch.float64))

        def forward(self, x):
            return (x * self.w).sum(-1, keepdim=True)

    X, Y, _ = _data()
    kernel = DoGKernel(Learned(), batch_shape=X.shape[:-2])
    kernel.extra = Learned()  # a trainable submodule outside the base kernel
    model = SingleTaskGP(X, Y, covar_module=kernel, outcome_transform=None)
    assert gpfit.ExactRBFLoss.of(model) is None


def test_models_outside_the_family_use_gpytorchs_loss():
    X, Y, _ = _data()
    matern = SingleTaskGP(
        X, Y, covar_module=MaternKernel(ard_num_dims=4, batch_shape=X.shape[:-2]), outcome_transform=None
    )
    assert gpfit.ExactRBFLoss.of(matern) is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputDataWarning)
        normalized = SingleTaskGP(X, Y, input_transform=Normalize(d=4), outcome_transform=None)
    assert gpfit.ExactRBFLoss.of(normalized) is None
    assert gpfit.fit(matern)  # still fitted, through GPyTorch's own loss


def test_a_failing_member_does_not_poison_the_others():
    """One member's NaN hyperparameters fail its factorisation; the others' values and gradients
    are what they are on their own, and only the failing member gets NaN."""
    X, Y, _ = _data(batch=(4,), n=10, d=3, seed=2)
    model = SingleTaskGP(X, Y, outcome_transform=None)
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    mll.compute_custom_loss = gpfit.ExactRBFLoss.of(model)
    params, _, batch = gpfit._per_member_parameters(mll)
    closure = gpfit._MemberClosure(mll.compute_custom_loss, params, batch.numel())
    state = closure.state
    healthy_values, healthy_grads = closure(state[1:], np.arange(1, 4))
    bad = state.copy()
    bad[0, :] = np.nan
    values, grads = closure(bad, np.arange(4))
    assert np.isnan(values[0]) and not grads[0].any()
    np.testing.assert_allclose(values[1:], healthy_values, rtol=1e-12)
    np.testing.assert_allclose(grads[1:], healthy_grads, rtol=1e-10, atol=1e-14)


def test_unknown_optimizer_option_is_named():
    X, Y, _ = _data(batch=(3,))
    model = SingleTaskGP(X, Y, outcome_transform=None)
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    mll.compute_custom_loss = gpfit.ExactRBFLoss.of(model)
    with pytest.raises(ValueError, match="unknown L-BFGS-B option 'tolerance'.*maxiter"):
        gpfit.fit_lbfgsb_per_member(mll, options={"tolerance": 1e-3})
