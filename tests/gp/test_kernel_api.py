"""The kernels' API as BoTorch users expect it: plain feature functions, named arguments, shapes
in the docstrings, clear errors, and docstring examples that run."""

from __future__ import annotations

import doctest
import inspect
import pickle

import pytest
import torch
from gpytorch.kernels import RBFKernel, ScaleKernel

import dogbo.gp.features as features_module
import dogbo.gp.kernels as kernels_module
import dogbo.gp.numerics as numerics_module
from dogbo import AdjustedDoGKernel, DoGKernel, FeatureTable, as_feature_map

pytestmark = pytest.mark.usefixtures("one_torch_thread")

DT = torch.float64


def phi(X: torch.Tensor) -> torch.Tensor:
    return torch.stack([X[..., 0] + X[..., 1], (X[..., 1:] ** 2).sum(-1)], dim=-1)


def rows(n: int, d: int = 3, seed: int = 0) -> torch.Tensor:
    return torch.rand(n, d, generator=torch.Generator().manual_seed(seed), dtype=DT)


# -- plain callables -----------------------------------------------------------------------------


@pytest.mark.parametrize("how", ["input_dim", "active_dims", "num_features"])
def test_a_plain_function_is_a_feature_map(how):
    kwargs = {
        "input_dim": {"input_dim": 3},
        "active_dims": {"active_dims": (0, 1, 2)},
        "num_features": {"num_features": 2},
    }[how]
    k = DoGKernel(phi, **kwargs).to(DT)
    assert k.num_features == 2 and k.feature_map.num_features == 2
    x = rows(7)
    ref = RBFKernel(ard_num_dims=2).to(DT)
    ref.lengthscale = k.base_kernel.lengthscale.detach()
    torch.testing.assert_close(k(x).to_dense(), ref(phi(x)).to_dense())
    # the same kernel as the wrapped function
    wrapped = DoGKernel(as_feature_map(phi, 2)).to(DT)
    wrapped.base_kernel.lengthscale = k.base_kernel.lengthscale.detach()
    torch.testing.assert_close(k(x).to_dense(), wrapped(x).to_dense())


def test_the_probe_is_one_call_on_a_tiny_input():
    calls = []

    def counted(X):
        calls.append(tuple(X.shape))
        return phi(X)

    DoGKernel(counted, input_dim=3)
    assert calls == [(1, 3)]
    assert as_feature_map(counted, input_dim=4).num_features == 2 and calls[-1] == (1, 4)


def test_a_function_whose_count_cannot_be_found_is_named():
    with pytest.raises(ValueError, match=r"num_features=m, or input_dim=d"):
        DoGKernel(phi)
    with pytest.raises(ValueError, match=r"1 x 1 probe input.*IndexError.*num_features=m"):
        DoGKernel(phi, input_dim=1)  # phi reads column 1
    with pytest.raises(ValueError, match=r"expected a tensor of shape \(1, m\)"):
        DoGKernel(lambda X: X.sum(-1), input_dim=3)
    with pytest.raises(TypeError, match="feature_map must be callable"):
        DoGKernel(42)


def test_num_features_must_agree_with_the_map():
    table = FeatureTable(rows(20), phi(rows(20)))
    assert DoGKernel(table, num_features=2).num_features == 2
    with pytest.raises(ValueError, match="num_features=3 but the feature map has num_features=2"):
        DoGKernel(table, num_features=3)


def test_a_function_of_the_wrong_width_or_with_nan_features_is_named():
    k = DoGKernel(phi, num_features=3)  # phi has 2 features
    with pytest.raises(ValueError, match=r"returned shape \(4, 2\).*expected \(4, 3\)"):
        k(rows(4)).to_dense()

    def holes(X):
        out = phi(X).clone()
        out[X[..., 0] > 0.5] = float("nan")
        return out

    k = DoGKernel(holes, num_features=2)
    x = rows(20)
    with pytest.raises(
        ValueError,
        match=r"non-finite features \(NaN or inf\) for \d+ of 20 input rows; "
        r"features must be finite. First such input row",
    ):
        k(x).to_dense()


def test_a_feature_map_object_with_nan_features_is_named():
    class Map:
        num_features = 1

        def __call__(self, X):
            return torch.full(X.shape[:-1] + (1,), float("inf"), dtype=X.dtype)

    with pytest.raises(ValueError, match="non-finite features"):
        DoGKernel(Map()).features(rows(3))


def test_bad_input_shapes_are_named():
    k = DoGKernel(phi, num_features=2)
    with pytest.raises(ValueError, match="batch_shape x n x d"):
        k.features(torch.rand(3, dtype=DT))
    with pytest.raises(ValueError, match="same number of columns d"):
        k.forward(rows(3), rows(4, d=2))
    table = FeatureTable(rows(10), phi(rows(10)))
    with pytest.raises(ValueError, match="expected X of shape batch_shape x n x 3"):
        DoGKernel(table)(rows(2, d=4)).to_dense()


def test_setting_a_plain_function_as_the_feature_map():
    k = DoGKernel(phi, input_dim=3)
    k.feature_map = lambda X: 2 * phi(X)
    torch.testing.assert_close(k.features(rows(3)), 2 * phi(rows(3)))
    with pytest.raises(ValueError, match=r"returned shape \(3, 1\).*expected \(3, 2\)"):
        k.feature_map = lambda X: X[..., :1]
        k.features(rows(3))


def test_a_kernel_on_a_plain_module_level_function_pickles():
    k = DoGKernel(phi, input_dim=3, batch_shape=torch.Size([2]))
    k2 = pickle.loads(pickle.dumps(k))
    torch.testing.assert_close(k2(rows(4)).to_dense(), k(rows(4)).to_dense())


def test_the_adjusted_kernel_takes_a_plain_function():
    k = AdjustedDoGKernel(phi, input_dim=3, batch_shape=torch.Size([2]))
    X = rows(10).reshape(2, 5, 3)
    k.update_mismatch(X, 6 * phi(X) + 1.0)
    assert k.num_features == 4 and k.features(rows(6)).shape == (2, 6, 4)


# -- named arguments ---------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [DoGKernel, AdjustedDoGKernel])
def test_active_dims_and_batch_shape_are_named_arguments(cls):
    params = inspect.signature(cls.__init__).parameters
    for name in ("active_dims", "batch_shape", "num_features", "input_dim"):
        assert name in params, name
    assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())  # nothing hidden
    with pytest.raises(TypeError):
        cls(phi, num_features=2, lengthscale_prior=None)  # not a DoG kernel argument


def test_named_active_dims_and_batch_shape_behave():
    k = DoGKernel(phi, active_dims=[0, 2, 3], batch_shape=torch.Size([4])).to(DT)
    assert k.batch_shape == torch.Size([4]) and k.base_kernel.batch_shape == torch.Size([4])
    assert k.active_dims.tolist() == [0, 2, 3]
    x = rows(5, d=4)
    sub = DoGKernel(phi, num_features=2, batch_shape=torch.Size([4])).to(DT)
    sub.base_kernel.lengthscale = k.base_kernel.lengthscale.detach()
    torch.testing.assert_close(k(x).to_dense(), sub(x[:, [0, 2, 3]]).to_dense())
    assert k(x).shape == (4, 5, 5) and k(x, diag=True).shape == (4, 5)
    adj = AdjustedDoGKernel(phi, active_dims=[0, 2, 3], batch_shape=torch.Size([4]))
    assert adj.batch_shape == torch.Size([4]) and adj.active_dims.tolist() == [0, 2, 3]
    assert ScaleKernel(adj, batch_shape=torch.Size([4]))(x).shape == (4, 5, 5)


# -- docstrings -----------------------------------------------------------------------------------


@pytest.mark.parametrize("obj", [DoGKernel, DoGKernel.forward, AdjustedDoGKernel])
def test_docstrings_state_shapes_and_give_an_example(obj):
    doc = inspect.getdoc(obj)
    assert "batch_shape x n x d" in doc and "Example:" in doc and ">>>" in doc


@pytest.mark.parametrize("module", [kernels_module, features_module, numerics_module])
def test_docstring_examples_run(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
