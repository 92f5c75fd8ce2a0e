"""The GP layer's numerics toolbox (one Cholesky, one Scale(RBF) test, one chunked posterior mean)
and the wrappers of private library names in dogbo.gp.compat."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from botorch.models import SingleTaskGP
from gpytorch.kernels import MaternKernel, RBFKernel, ScaleKernel
from linear_operator import settings as lo_settings
from linear_operator.utils.cholesky import psd_safe_cholesky
from linear_operator.utils.errors import NanError, NotPSDError
from linear_operator.utils.warnings import NumericalWarning

from dogbo import DoGKernel
from dogbo.gp import compat, numerics

pytestmark = pytest.mark.usefixtures("one_torch_thread")

DT = torch.float64


def spd(b: int, n: int, seed: int = 0) -> torch.Tensor:
    A = torch.randn(b, n, n, generator=torch.Generator().manual_seed(seed), dtype=DT)
    return A @ A.mT + n * torch.eye(n, dtype=DT)


def singular(n: int) -> torch.Tensor:
    v = torch.arange(1.0, n + 1, dtype=DT)
    return torch.outer(v, v)  # rank one: factorises with a little jitter


# -- psd_cholesky --------------------------------------------------------------------------------


def test_cholesky_of_definite_matrices_is_torchs():
    K = spd(4, 6)
    L, failed, jittered = numerics.psd_cholesky(K)
    assert failed is None and jittered is None
    assert torch.equal(L, torch.linalg.cholesky(K))


def test_cholesky_jitters_only_the_members_that_need_it_as_psd_safe_cholesky_does():
    K = spd(3, 5)
    K[1] = singular(5)
    with pytest.warns(NumericalWarning, match="added jitter"):
        L, failed, jittered = numerics.psd_cholesky(K)
    assert failed is None and jittered.tolist() == [False, True, False]
    assert torch.equal(L[[0, 2]], torch.linalg.cholesky(K[[0, 2]]))  # untouched, bit for bit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        assert torch.equal(L[1], psd_safe_cholesky(K[1]))  # GPyTorch's policy, GPyTorch's numbers
    assert (L[1] @ L[1].T - K[1]).abs().max() <= 1e-6


def test_cholesky_batch_shapes_and_settings():
    K = spd(6, 4).reshape(2, 3, 4, 4).clone()
    K[1, 2] = torch.diag(torch.tensor([1.0, 1.0, 1.0, -1e-6], dtype=DT))  # needs more than the first jitter
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        L, failed, jittered = numerics.psd_cholesky(K)
        assert L.shape == K.shape and jittered.shape == (2, 3) and jittered.sum() == 1 and jittered[1, 2]
        with lo_settings.cholesky_max_tries(1):  # only the smallest jitter: it fails, named
            with pytest.raises(
                numerics.FactorizationError,
                match=r"matrices \[5\] of the batch are not "
                r"positive definite",
            ) as err:
                numerics.psd_cholesky(K)
    assert err.value.members == [5] and err.value.reason == "not positive definite"
    assert isinstance(err.value, ValueError)
    with pytest.raises(ValueError, match="n x n"):
        numerics.psd_cholesky(torch.ones(3, 2, dtype=DT))


def test_cholesky_isolates_failing_members_when_asked():
    K = spd(4, 5)
    K[0] = float("nan")
    K[2] = -torch.eye(5, dtype=DT)  # no jitter helps
    with pytest.raises(numerics.FactorizationError, match=r"\[0\] of the batch are not finite"):
        numerics.psd_cholesky(K)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        with pytest.raises(
            numerics.FactorizationError,
            match=r"\[1\] of the batch are not positive definite "
            r"even with jitter",
        ):
            numerics.psd_cholesky(K[1:])  # member 1 of the slice is K[2]
        L, failed, jittered = numerics.psd_cholesky(K, isolate=True)
    assert failed.tolist() == [True, False, True, False] and jittered is None
    assert torch.equal(L[0], torch.eye(5, dtype=DT)) and torch.equal(L[2], torch.eye(5, dtype=DT))
    assert torch.equal(L[[1, 3]], torch.linalg.cholesky(K[[1, 3]]))


def test_cholesky_falls_back_to_one_member_at_a_time_only_when_a_member_stays_indefinite():
    K = spd(3, 4)
    K[0] = singular(4)
    K[1] = -torch.eye(4, dtype=DT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericalWarning)
        L, failed, jittered = numerics.psd_cholesky(K, isolate=True)
        assert torch.equal(L[0], psd_safe_cholesky(K[0]))
    assert failed.tolist() == [False, True, False] and jittered.tolist() == [True, False, False]
    with pytest.raises(NotPSDError):  # the premise: GPyTorch's own call gives up on the batch
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericalWarning)
            psd_safe_cholesky(K[:2])


# -- scaled_rbf -------------------------------------------------------------------------------------


def table_kernel():
    return DoGKernel(lambda X: X[..., :2], input_dim=3)


@pytest.mark.parametrize("features", [False, True])
def test_scaled_rbf_recognises_rbf_and_scale_rbf(features):
    rbf = RBFKernel(ard_num_dims=3)
    found = numerics.scaled_rbf(rbf, features=features)
    assert found.rbf is rbf and found.scale is None and found.features is None and found.outputscale is None
    sk = ScaleKernel(rbf)
    found = numerics.scaled_rbf(sk, features=features)
    assert found.rbf is rbf and found.scale is sk and found.features is None
    torch.testing.assert_close(found.outputscale, sk.outputscale)


def test_scaled_rbf_looks_through_feature_kernels_only_when_asked():
    dog = table_kernel()
    assert numerics.scaled_rbf(dog) is None and numerics.scaled_rbf(ScaleKernel(dog)) is None
    found = numerics.scaled_rbf(ScaleKernel(dog), features=True)
    assert found.rbf is dog.base_kernel and found.features is dog and found.scale is not None
    assert numerics.is_feature_kernel(dog) and not numerics.is_feature_kernel(RBFKernel())


def test_scaled_rbf_rejects_everything_else():
    class MyRBF(RBFKernel):
        pass

    for kernel in (
        MaternKernel(),
        ScaleKernel(MaternKernel()),
        MyRBF(),
        RBFKernel(active_dims=[0, 1]),
        ScaleKernel(RBFKernel(), active_dims=[0]),
        ScaleKernel(ScaleKernel(RBFKernel())),
        DoGKernel(lambda X: X, input_dim=2, base_kernel=MaternKernel()),
        DoGKernel(lambda X: X, input_dim=2, active_dims=[0, 1]),
        RBFKernel() + RBFKernel(),
    ):
        assert numerics.scaled_rbf(kernel, features=True) is None, kernel


# -- chunked_posterior_mean ---------------------------------------------------------------------------


@pytest.mark.parametrize("chunk", [None, 7, 1])
def test_chunked_posterior_mean_equals_botorchs_posterior_mean(chunk):
    g = torch.Generator().manual_seed(3)
    X = torch.rand(4, 9, 2, generator=g, dtype=DT)
    Y = torch.sin(6 * X).sum(-1, keepdim=True)
    model = SingleTaskGP(X, Y, outcome_transform=None).eval()
    rows = torch.rand(50, 2, generator=g, dtype=DT)
    with torch.no_grad():
        model(X[..., :1, :])  # builds the mean cache
    alpha = model.prediction_strategy.mean_cache  # 4 x 9
    const = model.mean_module.constant.detach()  # 4
    kernel = model.covar_module

    mean = numerics.chunked_posterior_mean(lambda xc: kernel(X, xc).to_dense(), rows, alpha, const, chunk_rows=chunk)
    expected = model.posterior(rows.unsqueeze(-2).unsqueeze(-3).expand(50, 4, 1, 2)).mean.squeeze(-1).squeeze(-1).T
    torch.testing.assert_close(mean, expected, rtol=1e-9, atol=1e-10)
    assert mean.shape == (4, 50) and not mean.requires_grad
    # GPyTorch's layout (rows x train) through a transposed view gives the same numbers
    view = numerics.chunked_posterior_mean(lambda xc: kernel(xc, X).to_dense().mT, rows, alpha, const, chunk_rows=chunk)
    torch.testing.assert_close(view, mean, rtol=1e-12, atol=1e-12)


def test_chunked_posterior_mean_splits_rows_and_respects_the_element_budget(monkeypatch):
    sizes = []

    def cross(xc):
        sizes.append(xc.shape[-2])
        return torch.ones(3, 5, xc.shape[-2], dtype=DT)

    out = numerics.chunked_posterior_mean(
        cross, torch.zeros(23, 2, dtype=DT), torch.ones(3, 5, dtype=DT), torch.zeros(3, dtype=DT), chunk_rows=10
    )
    assert sizes == [10, 10, 3] and torch.equal(out, torch.full((3, 23), 5.0, dtype=DT))
    sizes.clear()
    monkeypatch.setattr(numerics, "CHUNK_ELEMENTS", 3 * 5 * 4)  # 4 rows of a 3 x 5 x rows block
    numerics.chunked_posterior_mean(
        cross, torch.zeros(9, 2, dtype=DT), torch.ones(3, 5, dtype=DT), torch.zeros(3, dtype=DT)
    )
    assert sizes == [4, 4, 1]
    empty = numerics.chunked_posterior_mean(
        cross, torch.zeros(0, 2, dtype=DT), torch.ones(3, 5, dtype=DT), torch.zeros(3, dtype=DT)
    )
    assert empty.shape == (3, 0)


# -- compat -----------------------------------------------------------------------------------------


def test_compat_names_still_exist_in_the_installed_libraries():
    """Each private library name dogbo relies on, called once: an upgrade that renames one fails here."""
    z = torch.tensor([-40.0, -1.0, 0.0, 3.0], dtype=DT)
    h = torch.distributions.Normal(0.0, 1.0)
    phi, Phi = h.log_prob(z[1:]).exp(), h.cdf(z[1:])
    torch.testing.assert_close(compat.log_ei_helper(z)[1:], (phi + z[1:] * Phi).log())
    assert torch.isfinite(compat.log_ei_helper(z)).all()  # stable in the far tail
    value, grad = compat.handle_numerical_errors(NanError("NaN in the covariance"), np.zeros(3))
    assert np.isnan(value).all() and grad.shape == (3,)
    value, _ = compat.handle_numerical_errors(
        RuntimeError(
            "linalg.cholesky: The factorization could not be completed because the input is not positive-definite"
        ),
        np.zeros(3),
    )
    assert np.isnan(value).all()
    for error in (NotPSDError("not p.d. after jitter"), RuntimeError("something else")):
        with pytest.raises(RuntimeError, match=str(error)):
            compat.handle_numerical_errors(error, np.zeros(3))
    X = torch.rand(5, 6, 2, dtype=DT)
    assert compat.model_batch_shape(SingleTaskGP(X, X[..., :1])) == torch.Size([5])
    assert compat.model_batch_shape(SingleTaskGP(X, X)) == torch.Size([5, 2])  # runs x outputs
    t = torch.zeros(3)
    v = compat.tensor_version(t)
    t[0] = 1.0
    assert compat.tensor_version(t) == v + 1
    assert set(compat.TESTED_WITH) == {"torch", "linear_operator", "gpytorch", "botorch"}
