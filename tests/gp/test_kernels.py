"""Tests for dogbo.gp.kernels: DoGKernel and AdjustedDoGKernel, alone and inside BoTorch."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch
from botorch.acquisition import LogExpectedImprovement, qLogNoisyExpectedImprovement
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.optim import optimize_acqf_discrete
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.mlls import ExactMarginalLogLikelihood

import dogbo.gp.kernels as dk
import dogbo.gp.mismatch as mismatch
from dogbo.gp.features import FeatureTable, as_feature_map
from dogbo.gp.kernels import AdjustedDoGKernel, DoGKernel

D = 3
M = 2
DT = torch.float64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def phi_fn(X: torch.Tensor) -> torch.Tensor:
    """A smooth 2-column feature of x (row-wise)."""
    return torch.stack([4.0 * torch.sin(3.0 * X[..., 0]) + X[..., 1], X.sum(-1) ** 2], dim=-1)


def hw_fn(X: torch.Tensor) -> torch.Tensor:
    """'Hardware' features over a 30 s episode: 6x the 5 s simulation plus a smooth mismatch."""
    return 6.0 * phi_fn(X) + 6.0 * torch.stack([torch.cos(4.0 * X[..., 2]), X[..., 0] - X[..., 1]], dim=-1)


@pytest.fixture(scope="module")
def table() -> FeatureTable:
    gen = torch.Generator().manual_seed(0)
    grid = torch.rand(400, D, generator=gen, dtype=DT)
    return FeatureTable(grid, phi_fn(grid))


@pytest.fixture(scope="module")
def fmap():
    return as_feature_map(phi_fn, M)


def rows(table: FeatureTable, *shape: int, seed: int = 1) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return table.grid[torch.randint(0, len(table), shape, generator=gen)]


def distinct_rows(table: FeatureTable, b: int, k: int, seed: int = 1) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.stack([table.grid[torch.randperm(len(table), generator=gen)[:k]] for _ in range(b)])


def set_lengthscale(kernel, values) -> torch.Tensor:
    ls = torch.as_tensor(values, dtype=DT)
    kernel.base_kernel.lengthscale = ls.expand_as(kernel.base_kernel.lengthscale)
    return kernel.base_kernel.lengthscale.detach()


# -- DoGKernel: shapes, equality with RBF on phi -------------------------------------------------


@pytest.mark.parametrize("use_table", [True, False])
@pytest.mark.parametrize(
    "batch_shape, x1_batch",
    [((), ()), ((), (2,)), ((3,), ()), ((3,), (3,)), ((3,), (2, 3))],
)
def test_dog_shapes_diag_and_equality_with_rbf(table, fmap, use_table, batch_shape, x1_batch):
    bs = torch.Size(batch_shape)
    k = DoGKernel(table if use_table else fmap, batch_shape=bs)
    assert k.batch_shape == bs
    ls = set_lengthscale(k, [0.7, 2.5])
    x1 = rows(table, *x1_batch, 5)
    x2 = rows(table, *x1_batch, 4, seed=2)
    out_bs = torch.broadcast_shapes(torch.Size(x1_batch), bs)
    K = k(x1, x2).to_dense()
    assert K.shape == out_bs + torch.Size([5, 4])
    ref = RBFKernel(ard_num_dims=M, batch_shape=bs).to(DT)
    ref.lengthscale = ls
    K_ref = ref(phi_fn(x1), phi_fn(x2)).to_dense()
    torch.testing.assert_close(K, K_ref.expand_as(K))
    Kd = k(x1, diag=True)
    assert Kd.shape == out_bs + torch.Size([5])
    torch.testing.assert_close(Kd, k(x1).to_dense().diagonal(dim1=-2, dim2=-1))


def test_default_base_kernel_lengthscale_starts_at_column_std(table, fmap):
    k = DoGKernel(table, batch_shape=torch.Size([2]))
    assert isinstance(k.base_kernel, RBFKernel) and k.base_kernel.ard_num_dims == M
    assert k.base_kernel.lengthscale.shape == (2, 1, M)
    torch.testing.assert_close(
        k.base_kernel.lengthscale[0, 0].detach().double(), table.values.std(0), rtol=1e-6, atol=0
    )
    # a plain function gives no column scales: GPyTorch's default initial lengthscale
    assert torch.allclose(DoGKernel(fmap).base_kernel.lengthscale, RBFKernel().lengthscale)
    # adjusted ("concat"): the ḡ columns (units of d = Δφ / s) start at the φ columns' std / s
    adj = AdjustedDoGKernel(table, scale=4.0)
    std = table.values.std(0)
    torch.testing.assert_close(
        adj.base_kernel.lengthscale[0].detach().double(), torch.cat([std, std / 4.0]), rtol=1e-6, atol=0
    )
    diff = AdjustedDoGKernel(table, scale=4.0, variant="difference")  # φ_sim − s·ḡ is in φ's units
    torch.testing.assert_close(diff.base_kernel.lengthscale[0].detach().double(), std, rtol=1e-6, atol=0)


def test_custom_base_kernel_and_batch_shape_mismatch(table):
    base = RBFKernel(ard_num_dims=M, batch_shape=torch.Size([2]))
    k = DoGKernel(table, base_kernel=base)
    assert k.base_kernel is base and k.batch_shape == (2,)
    with pytest.raises(ValueError, match="batch_shape"):
        DoGKernel(table, base_kernel=base, batch_shape=torch.Size([3]))
    with pytest.raises(ValueError, match="ard_num_dims"):
        DoGKernel(table, base_kernel=RBFKernel(ard_num_dims=5))


def test_base_kernel_active_dims_select_feature_columns(table):
    base = RBFKernel(active_dims=torch.tensor([1]))
    k = DoGKernel(table, base_kernel=base).to(DT)
    x = rows(table, 6)
    ref = RBFKernel().to(DT)
    ref.lengthscale = base.lengthscale.detach()
    torch.testing.assert_close(k(x).to_dense(), ref(phi_fn(x)[..., 1:]).to_dense())


def test_active_dims_apply_to_x_before_phi(table):
    # phi on columns (0, 2) of a 4-column input
    fm = as_feature_map(lambda X: table(X), M)
    sub = DoGKernel(fm).to(DT)
    k = DoGKernel(fm, active_dims=(0, 2, 3)).to(DT)  # keep 3 of 4 columns (the table's d)
    x3 = rows(table, 5)
    x4 = torch.cat([x3[:, :1], torch.rand(5, 1, dtype=DT), x3[:, 1:]], dim=-1)
    sub.base_kernel.lengthscale = k.base_kernel.lengthscale.detach()
    torch.testing.assert_close(k(x4).to_dense(), sub(x3).to_dense())
    # and inside a ScaleKernel (which takes the active dims over from its base kernel)
    sk = ScaleKernel(k).to(DT)
    torch.testing.assert_close(sk(x4).to_dense(), sk.outputscale * sub(x3).to_dense())


def test_last_dim_is_batch_not_supported(table):
    k = DoGKernel(table)
    x = rows(table, 4)
    with pytest.raises(NotImplementedError):
        k.forward(x, x, last_dim_is_batch=True)
    with pytest.raises(NotImplementedError):
        DoGKernel(table, last_dim_is_batch=True)


def test_gradients_reach_base_hyperparameters(table):
    k = ScaleKernel(DoGKernel(table, batch_shape=torch.Size([2])), batch_shape=torch.Size([2])).to(DT)
    x = rows(table, 2, 6)
    k(x).to_dense().sum().backward()
    g_ls = k.base_kernel.base_kernel.raw_lengthscale.grad
    assert g_ls is not None and g_ls.shape == (2, 1, M) and bool((g_ls.abs() > 0).all())
    assert k.raw_outputscale.grad is not None and bool((k.raw_outputscale.grad.abs() > 0).all())


@pytest.mark.parametrize("use_table", [True, False])
def test_float32_and_float64(table, fmap, use_table):
    k64 = DoGKernel(table if use_table else fmap).to(DT)
    k32 = copy.deepcopy(k64).float()
    x = rows(table, 7)
    K64 = k64(x).to_dense()
    x32 = x.float()
    K32 = k32(x32).to_dense()
    assert K64.dtype == torch.float64 and K32.dtype == torch.float32
    torch.testing.assert_close(K32.double(), K64, atol=1e-5, rtol=1e-4)


# -- cache -------------------------------------------------------------------------------------


def test_cache_hits_and_feature_map_change(table):
    k = DoGKernel(table)
    x = rows(table, 6)
    f1 = k.features(x)
    assert k.features(x) is f1 and k._cache.hits == 1
    new_values = table.values * 2.0 + 1.0
    k.feature_map = FeatureTable(table.grid, new_values)
    torch.testing.assert_close(k.features(x), phi_fn(x) * 2.0 + 1.0)
    with pytest.raises(ValueError, match="features"):
        k.feature_map = as_feature_map(lambda X: X, D)


def test_cache_sees_in_place_change_of_input(table):
    k = DoGKernel(table)
    x = rows(table, 6).clone()
    k.features(x)
    x.copy_(rows(table, 6, seed=9))
    torch.testing.assert_close(k.features(x), phi_fn(x))


def test_clear_cache(table):
    calls = []

    def counting(X):
        calls.append(X.shape)
        return phi_fn(X)

    k = DoGKernel(as_feature_map(counting, M))
    x = rows(table, 5)
    k.features(x)
    k.features(x)
    assert len(calls) == 1
    k.clear_cache()
    assert len(k._cache) == 0
    k.features(x)
    assert len(calls) == 2


def test_prefix_and_expanded_inputs_reuse_cached_rows(table):
    calls = []

    def counting(X):
        calls.append(tuple(X.shape))
        return phi_fn(X)

    k = DoGKernel(as_feature_map(counting, M))
    train = rows(table, 8)
    test = rows(table, 5, 1, seed=3)
    k.features(train)
    full = torch.cat([train.expand(5, 8, D), test], dim=-2)  # what ExactGP builds in eval mode
    out = k.features(full)
    torch.testing.assert_close(out, phi_fn(full))
    assert calls[-1] == (5, 1, D)  # only the test rows were computed
    fresh = DoGKernel(as_feature_map(counting, M))
    expanded = train.expand(4, 8, D).contiguous()
    torch.testing.assert_close(fresh.features(expanded), phi_fn(expanded))
    assert calls[-1] == (1, 8, D)  # one copy of rows repeated along a batch dim


def test_cache_not_used_with_input_gradients(table, fmap):
    k = DoGKernel(fmap).to(DT)
    x = rows(table, 4).clone().requires_grad_(True)
    k(x, rows(table, 3)).to_dense().sum().backward()
    assert x.grad is not None and bool((x.grad.abs() > 0).any())
    assert all(entry[0] is not x for entry in k._cache._entries)  # the input with grad: not cached


# -- copies share the table ---------------------------------------------------------------------


def test_deepcopy_and_getitem_share_the_table(table):
    k = DoGKernel(table, batch_shape=torch.Size([3]))
    c = copy.deepcopy(k)
    assert c.feature_map is table and c._state is k._state
    assert c.base_kernel is not k.base_kernel  # hyperparameters are copied
    assert "feature" not in " ".join(name for name, _ in k.named_buffers())
    k0 = k[0]
    assert k0.batch_shape == torch.Size([]) and k0.feature_map is table
    x = rows(table, 5)
    torch.testing.assert_close(k0(x).to_dense(), k(x).to_dense()[0])
    ke = k.expand_batch(torch.Size([2, 3]))
    assert ke.batch_shape == (2, 3) and ke.feature_map is table
    assert tuple(ke(x).to_dense().shape) == (2, 3, 5, 5)
    sk = ScaleKernel(k, batch_shape=torch.Size([3]))
    assert sk[1].base_kernel.feature_map is table


def test_getitem_keeps_active_dims(table):
    k = DoGKernel(as_feature_map(lambda X: table(X), M), active_dims=(0, 1, 3), batch_shape=torch.Size([2]))
    k1 = k[1]
    assert torch.equal(k1.active_dims, torch.tensor([0, 1, 3]))
    assert torch.equal(k.active_dims, torch.tensor([0, 1, 3]))


def test_feature_map_change_is_seen_by_copies(table):
    k = DoGKernel(table)
    c = copy.deepcopy(k)
    x = rows(table, 4)
    c.features(x)
    k.feature_map = FeatureTable(table.grid, -table.values)
    torch.testing.assert_close(c.features(x), -phi_fn(x))


# -- AdjustedDoGKernel: mismatch GP -----------------------------------------------------------


def test_adjusted_without_observations_is_rbf_on_phi_and_zeros(table):
    k = AdjustedDoGKernel(table)
    assert k.num_features == 2 * M and k.base_kernel.ard_num_dims == 2 * M
    x = rows(table, 6)
    assert torch.equal(k.mismatch_mean(x), torch.zeros(6, M, dtype=DT))
    f = k.features(x)
    torch.testing.assert_close(f, torch.cat([phi_fn(x), torch.zeros(6, M, dtype=DT)], dim=-1))
    ls = set_lengthscale(k, [0.5, 1.5, 1.0, 1.0])
    ref = RBFKernel(ard_num_dims=2 * M).to(DT)
    ref.lengthscale = ls
    torch.testing.assert_close(k(x).to_dense(), ref(f).to_dense())
    kd = AdjustedDoGKernel(table, variant="difference")
    assert kd.num_features == M
    torch.testing.assert_close(kd.features(x), phi_fn(x))


def test_mismatch_interpolates_d_at_observations(table):
    k = AdjustedDoGKernel(table, mismatch_noise=1e-8)
    X = distinct_rows(table, 1, 8)[0]
    k.update_mismatch(X, hw_fn(X))
    d = (phi_fn(X) - (5 / 30) * hw_fn(X)) / 10.0
    torch.testing.assert_close(k.mismatch_targets, d)
    gbar = k.mismatch_mean(X)
    assert (gbar - d).abs().max() < 1e-3 * d.abs().max()
    torch.testing.assert_close(k.features(X)[..., M:], gbar)
    assert k.mismatch_model is not None and k.num_observations == 8


def test_mismatch_with_inferred_noise_tracks_d(table):
    k = AdjustedDoGKernel(table)
    X = distinct_rows(table, 1, 10)[0]
    k.update_mismatch(X, hw_fn(X))
    d = k.mismatch_targets
    assert (k.mismatch_mean(X) - d).abs().max() < 0.1 * d.abs().max()


def test_one_observation_gives_constant_gbar(table):
    k = AdjustedDoGKernel(table)
    X = table.grid[[5]]
    k.update_mismatch(X, hw_fn(X))
    d = k.mismatch_targets[0]
    gbar = k.mismatch_mean(rows(table, 7))
    torch.testing.assert_close(gbar, d.expand(7, M))
    assert k.mismatch_model is None


@pytest.mark.parametrize("batch", [(), (3,)])
def test_zero_mean_mismatch_gp_interpolates_and_tends_to_zero_far_away(table, batch):
    B = batch[0] if batch else 1
    X = distinct_rows(table, B, 8).reshape(*batch, 8, D)
    far = torch.full((B, 4, D), 40.0, dtype=DT)  # far outside the box (the GP is queried directly)
    limits = {}
    for mean in ("constant", "zero"):
        k = AdjustedDoGKernel(table, batch_shape=batch, mismatch_noise=1e-8, mismatch_mean=mean)
        k.update_mismatch(X, hw_fn(X))
        d = k.mismatch_targets
        gbar = k.mismatch_mean(X)
        assert (gbar - d).abs().max() < 1e-3 * d.abs().max()
        limits[mean] = k.mismatch.mean(far, None)
        if mean == "zero":  # ḡ is the GP's posterior mean in units of d (here scaled by its RMS)
            rms = d.square().mean(-2, keepdim=True).sqrt()
            x = rows(table, B, 5).reshape(*batch, 5, D)
            torch.testing.assert_close(k.mismatch_mean(x), k.mismatch_model.posterior(x).mean * rms)
    d_mean = k.mismatch_targets.reshape(B, 8, M).mean(-2, keepdim=True)
    assert limits["zero"].abs().max() < 1e-6
    torch.testing.assert_close(
        limits["constant"], d_mean.expand(B, 4, M), rtol=0.05, atol=0.05
    )  # a constant mean tends to the mean d


def test_zero_mean_mismatch_gp_is_fitted_from_one_observation(table):
    k = AdjustedDoGKernel(table, mismatch_mean="zero")
    X = table.grid[[5]]
    k.update_mismatch(X, hw_fn(X))
    assert k.mismatch_model is not None and k.mismatch_prior_mean == "zero"
    d = k.mismatch_targets[0]
    at = k.mismatch_mean(X)[0]
    assert (at.sign() == d.sign()).all() and (at.abs() <= d.abs() + 1e-12).all()  # shrunk towards 0
    others = k.mismatch_mean(rows(table, 7))
    assert not torch.allclose(others, at.expand(7, M))  # not a constant


def test_mismatch_gp_on_phi_is_a_function_of_the_simulated_features(table):
    # two grid rows per φ value, at different x: ḡ must agree on each pair
    g = torch.Generator().manual_seed(4)
    x = torch.rand(200, D, generator=g, dtype=DT)
    phi = torch.rand(100, 1, generator=g, dtype=DT).repeat(2, 1) * 50
    tab = FeatureTable(x, phi)
    k = AdjustedDoGKernel(tab, mismatch_space="phi", mismatch_noise=1e-8)
    X = x[[3, 50, 120, 170]]
    k.update_mismatch(X, 6.0 * tab(X) * torch.tensor([[0.2], [1.0], [0.9], [0.1]], dtype=DT))
    assert k.mismatch_space == "phi" and k.mismatch_model.train_inputs[0].shape == (4, 1)
    inputs = k.mismatch_model.train_inputs[0]
    assert inputs.min() >= 0 and inputs.max() <= 1  # scaled by the table's range
    gbar = k.mismatch_mean(x)
    torch.testing.assert_close(gbar[:100], gbar[100:])
    d = k.mismatch_targets
    assert (k.mismatch_mean(X) - d).abs().max() < 1e-3 * d.abs().max()  # and it interpolates d
    with pytest.raises(ValueError, match=r"mismatch_space must be one of \('x', 'phi'\)"):
        AdjustedDoGKernel(tab, mismatch_space="features")


def test_mismatch_gp_on_phi_of_a_user_feature_function(fmap):
    # no table: φ is scaled by the range of the observed φ_sim
    k = AdjustedDoGKernel(fmap, mismatch_space="phi", mismatch_noise=1e-8)
    X = torch.rand(6, D, generator=torch.Generator().manual_seed(8), dtype=DT)
    k.update_mismatch(X, hw_fn(X))
    inputs = k.mismatch_model.train_inputs[0]  # one copy per output column (BoTorch's multi-output batch)
    assert inputs.shape == (M, 6, M)
    inputs = inputs[0]
    torch.testing.assert_close(inputs.amin(0), torch.zeros(M, dtype=DT))
    torch.testing.assert_close(inputs.amax(0), torch.ones(M, dtype=DT))
    d = k.mismatch_targets
    assert (k.mismatch_mean(X) - d).abs().max() < 1e-3 * d.abs().max()


def test_unknown_mismatch_mean_is_named(table):
    with pytest.raises(ValueError, match=r"mismatch_mean must be one of \('constant', 'zero'\)"):
        AdjustedDoGKernel(table, mismatch_mean="linear")


def test_observations_accumulate_and_cache_is_cleared(table):
    k = AdjustedDoGKernel(table, mismatch_noise=1e-6)
    X = distinct_rows(table, 1, 6)[0]
    x = rows(table, 5, seed=7)
    before = k.features(x)
    k.update_mismatch(X[:3], hw_fn(X[:3]))
    after1 = k.features(x)
    assert not torch.equal(before, after1)
    k.update_mismatch(X[3:], hw_fn(X[3:]))
    assert k.num_observations == 6
    after2 = k.features(x)
    assert not torch.equal(after1, after2)
    torch.testing.assert_close(after2[..., M:], k.mismatch_mean(x))
    assert (k.mismatch_mean(X) - k.mismatch_targets).abs().max() < 1e-3


def test_learn_scale_uses_std_of_raw_differences(table):
    k = AdjustedDoGKernel(table, learn_scale=True)
    X = distinct_rows(table, 1, 5)[0]
    k.update_mismatch(X[:1], hw_fn(X[:1]))
    assert float(k.mismatch_scale) == 10.0  # one point: the initial scale
    k.update_mismatch(X[1:], hw_fn(X[1:]))
    raw = phi_fn(X) - (5 / 30) * hw_fn(X)
    torch.testing.assert_close(k.mismatch_scale.reshape(()), raw.std())
    torch.testing.assert_close(k.mismatch_targets, raw / raw.std())


def test_difference_variant(table):
    k = AdjustedDoGKernel(table, variant="difference", scale=4.0, mismatch_noise=1e-6)
    X = distinct_rows(table, 1, 6)[0]
    k.update_mismatch(X, hw_fn(X))
    x = rows(table, 9)
    torch.testing.assert_close(k.features(x), phi_fn(x) - 4.0 * k.mismatch_mean(x))
    # at the observed points phi_sim - s*gbar recovers c * phi_hw
    torch.testing.assert_close(k.features(X), (5 / 30) * hw_fn(X), atol=1e-3, rtol=1e-3)


def test_chunked_means_equal_botorch_posterior_mean(table, fmap, monkeypatch):
    monkeypatch.setattr(mismatch, "MEAN_CHUNK_ROWS", 37)  # force many chunks
    X = distinct_rows(table, 2, 7)
    phw = hw_fn(X) + torch.randn(X.shape[:-1] + (M,), generator=torch.Generator().manual_seed(4), dtype=DT)
    kt = AdjustedDoGKernel(table, batch_shape=torch.Size([2]))
    kt.update_mismatch(X, phw)
    q = table.grid[:150]
    post = kt.mismatch_model.posterior(q.unsqueeze(0)).mean  # 2 x 150 x M
    torch.testing.assert_close(kt.mismatch.gbar_grid[:, :150], post)
    torch.testing.assert_close(kt.mismatch_mean(q), post)
    # the generic (non-table) path on the same map and data gives the same numbers
    kf = AdjustedDoGKernel(as_feature_map(lambda Z: table(Z), M), batch_shape=torch.Size([2]))
    kf.update_mismatch(X, phw)
    postf = kf.mismatch_model.posterior(q.unsqueeze(0)).mean
    torch.testing.assert_close(kf.mismatch_mean(q), postf)
    torch.testing.assert_close(kf.mismatch_mean(q.expand(3, 2, 150, D)), postf.expand(3, 2, 150, M))


def test_batched_mismatch_gps_differ_per_member(table):
    b = 3
    X = distinct_rows(table, b, 6)
    shift = torch.tensor([0.0, 3.0, -3.0], dtype=DT).reshape(b, 1, 1)
    k = AdjustedDoGKernel(table, batch_shape=torch.Size([b]), mismatch_noise=1e-6)
    k.update_mismatch(X, hw_fn(X) + shift * 6.0 * X[..., :1])
    assert k.mismatch_model.train_inputs[0].shape[0] == b
    x = rows(table, 10, seed=5)
    gbar = k.mismatch_mean(x)
    assert gbar.shape == (b, 10, M)
    for i in range(b):
        for j in range(i + 1, b):
            assert (gbar[i] - gbar[j]).abs().max() > 1e-2
    # each member interpolates its own targets
    assert (k.mismatch_mean(X) - k.mismatch_targets).abs().max() < 1e-3
    f = k.features(x)
    assert f.shape == (b, 10, 2 * M)
    torch.testing.assert_close(f[..., M:], gbar)
    # kernel[i] sees member i's mismatch; copies share the state
    for i in range(b):
        ki = k[i]
        assert ki.batch_shape == torch.Size([]) and ki._state is k._state
        torch.testing.assert_close(ki.features(x), f[i])
        torch.testing.assert_close(ki(x).to_dense(), k(x).to_dense()[i])
    ke = k.expand_batch(torch.Size([2, b]))
    torch.testing.assert_close(ke.features(x), f.expand(2, b, 10, 2 * M))


def test_batched_generic_path_getitem(table):
    b = 2
    X = distinct_rows(table, b, 5)
    fm = as_feature_map(lambda Z: table(Z), M)
    k = AdjustedDoGKernel(fm, batch_shape=torch.Size([b]), variant="difference")
    k.update_mismatch(X, hw_fn(X) * torch.tensor([1.0, 1.5], dtype=DT).reshape(b, 1, 1))
    x = rows(table, 6, seed=8)
    f = k.features(x)
    torch.testing.assert_close(k[1].features(x), f[1])
    torch.testing.assert_close(k[1].features(x.expand(4, 6, D)), f[1].expand(4, 6, M))


def test_update_mismatch_validation(table):
    k = AdjustedDoGKernel(table, batch_shape=torch.Size([2]))
    X = distinct_rows(table, 2, 3)
    with pytest.raises(ValueError, match="shape"):
        k.update_mismatch(X[0], hw_fn(X[0]))
    with pytest.raises(ValueError, match="phi_hw"):
        k.update_mismatch(X, hw_fn(X)[..., :1])
    with pytest.raises(ValueError, match="unit cube"):
        k.update_mismatch(X + 1.0, hw_fn(X))
    off = X.clone()
    off[0, 0, 0] = 0.5 + 1e-9
    with pytest.raises(ValueError, match="not on the FeatureTable grid"):
        k.update_mismatch(off, hw_fn(X))
    assert k.num_observations == 0
    with pytest.raises(ValueError, match="variant"):
        AdjustedDoGKernel(table, variant="sum")
    with pytest.raises(NotImplementedError):
        AdjustedDoGKernel(table, batch_shape=torch.Size([2, 2]))


def test_feature_map_change_refits_mismatch(table):
    k = AdjustedDoGKernel(table, mismatch_noise=1e-6)
    X = distinct_rows(table, 1, 5)[0]
    k.update_mismatch(X, hw_fn(X))
    d_old = k.mismatch_targets.clone()
    k.feature_map = FeatureTable(table.grid, table.values + 10.0)
    torch.testing.assert_close(k.mismatch_targets, d_old + 1.0)
    assert (k.mismatch_mean(X) - k.mismatch_targets).abs().max() < 1e-3


def test_mismatch_gp_is_not_a_parameter_of_the_kernel(table):
    k = AdjustedDoGKernel(table)
    X = distinct_rows(table, 1, 5)[0]
    k.update_mismatch(X, hw_fn(X))
    own = {id(p) for p in k.parameters()}
    assert own == {id(p) for p in k.base_kernel.parameters()}
    assert not any(id(p) in own for p in k.mismatch_model.parameters())
    assert all(not name.startswith("_state") for name in k.state_dict())


# -- BoTorch integration ----------------------------------------------------------------------


def objective(X: torch.Tensor) -> torch.Tensor:
    f = phi_fn(X)
    return -((f[..., 0] - 2.0) ** 2) - 0.3 * f[..., 1]


def make_model(kernel, X, Y):
    model = SingleTaskGP(X, Y, covar_module=ScaleKernel(kernel, batch_shape=kernel.batch_shape))
    fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
    return model


@pytest.mark.parametrize("kind", ["dog", "adjusted", "difference"])
def test_botorch_loop(table, kind):
    X = distinct_rows(table, 1, 10, seed=11)[0]
    Y = objective(X).unsqueeze(-1)
    if kind == "dog":
        kernel = DoGKernel(table)
    else:
        kernel = AdjustedDoGKernel(table, variant="concat" if kind == "adjusted" else "difference")
        kernel.update_mismatch(X[:6], hw_fn(X[:6]))
    g_state = None if kind == "dog" else copy.deepcopy(kernel.mismatch_model.state_dict())
    before = kernel.base_kernel.raw_lengthscale.detach().clone()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        model = make_model(kernel, X, Y)
    assert not torch.equal(before, kernel.base_kernel.raw_lengthscale.detach())  # outer fit trained it
    if g_state is not None:  # ... but not the mismatch GP
        for name, value in kernel.mismatch_model.state_dict().items():
            assert torch.equal(value, g_state[name]), name
    choices = table.grid
    ei = LogExpectedImprovement(model, best_f=Y.max())
    cand, val = optimize_acqf_discrete(ei, q=1, choices=choices)
    assert table.contains(cand).all()
    all_vals = ei(choices.unsqueeze(-2))
    assert torch.isfinite(all_vals).all()
    torch.testing.assert_close(val.reshape(()), all_vals.max())
    qnei = qLogNoisyExpectedImprovement(model, X_baseline=X)
    cand2, val2 = optimize_acqf_discrete(qnei, q=2, choices=choices[:120])
    assert cand2.shape == (2, D) and table.contains(cand2).all()
    assert torch.isfinite(val2).all()
    # the model's predictions are those of a GP with k = outputscale * RBF(phi(x), phi(x'))
    post = model.posterior(choices[:20])
    assert post.mean.shape == (20, 1) and torch.isfinite(post.variance).all()


def test_botorch_batched_model_per_member(table):
    b = 2
    X = distinct_rows(table, b, 8, seed=12)
    Y = objective(X).unsqueeze(-1) + torch.tensor([0.0, 1.0], dtype=DT).reshape(b, 1, 1)
    kernel = AdjustedDoGKernel(table, batch_shape=torch.Size([b]))
    kernel.update_mismatch(X[:, :4], hw_fn(X[:, :4]) * torch.tensor([1.0, 1.3], dtype=DT).reshape(b, 1, 1))
    model = make_model(kernel, X, Y)
    cands = table.grid[:300]
    post = model.posterior(cands.unsqueeze(-2).unsqueeze(-3))  # 300 x 1 x 1 x d -> per member
    assert post.mean.shape == (300, b, 1, 1)
    ei = LogExpectedImprovement(model, best_f=Y.max(dim=-2).values)
    vals = ei(cands.unsqueeze(-2).unsqueeze(-3))
    assert vals.shape == (300, b) and torch.isfinite(vals).all()
    # member j of the batched model == an unbatched model with member j's data and hyperparameters
    for j in range(b):
        mj = SingleTaskGP(X[j], Y[j], covar_module=model.covar_module[j])
        mj.likelihood.noise = model.likelihood.noise[j].detach()
        mj.mean_module.constant = model.mean_module.constant[j].detach()
        mj.outcome_transform.means = model.outcome_transform.means[j]
        mj.outcome_transform.stdvs = model.outcome_transform.stdvs[j]
        mj.outcome_transform._stdvs_sq = model.outcome_transform._stdvs_sq[j]
        mj.eval()
        torch.testing.assert_close(mj.posterior(cands).mean, post.mean[:, j, 0])


def test_outer_model_sees_update_after_train_eval(table):
    X = distinct_rows(table, 1, 8, seed=13)[0]
    Y = objective(X).unsqueeze(-1)
    kernel = AdjustedDoGKernel(table)
    model = make_model(kernel, X, Y)
    cands = table.grid[:50]
    m0 = model.posterior(cands).mean
    kernel.update_mismatch(X[:5], hw_fn(X[:5]))
    model.train()
    model.eval()
    m1 = model.posterior(cands).mean
    fresh = SingleTaskGP(X, Y, covar_module=copy.deepcopy(model.covar_module))
    fresh.load_state_dict(model.state_dict())
    fresh.eval()
    torch.testing.assert_close(m1, fresh.posterior(cands).mean)
    assert not torch.allclose(m0, m1)


def test_module_feature_map_is_not_registered_or_trained(table):
    class Net(torch.nn.Module):
        num_features = M

        def __init__(self, scale):
            super().__init__()
            self.w = torch.nn.Parameter(torch.tensor(scale, dtype=DT))

        def forward(self, X):
            return phi_fn(X) * self.w

    k = DoGKernel(Net(1.0))
    assert all(name.startswith("base_kernel") for name, _ in k.named_parameters())
    k.feature_map = Net(2.0)
    assert "feature_map" not in dict(k.named_modules())
    with torch.no_grad():
        torch.testing.assert_close(k.features(table.grid[:3]), 2.0 * phi_fn(table.grid[:3]))


def test_public_api():
    import dogbo
    from dogbo import AdjustedDoGKernel, DoGKernel, FeatureTable  # noqa: F401

    assert DoGKernel is dogbo.gp.kernels.DoGKernel and FeatureTable is dogbo.gp.features.FeatureTable
    assert set(dogbo.__all__) >= {"DoGKernel", "AdjustedDoGKernel", "FeatureTable"}


@pytest.mark.parametrize("mean,inputs", [("constant", "x"), ("zero", "x"), ("constant", "phi")])
@pytest.mark.parametrize("m,batch", [(1, (3,)), (M, (3,)), (M, ())])
def test_mismatch_mean_on_the_grid_fast_path_equals_the_kernel_call(table, m, batch, mean, inputs):
    tab = table if m == M else FeatureTable(table.grid, table.values[:, :1])
    k = AdjustedDoGKernel(tab, batch_shape=batch, mismatch_mean=mean, mismatch_space=inputs)
    B = batch[0] if batch else 1
    X = distinct_rows(tab, B, 6).reshape(*batch, 6, D)
    k.update_mismatch(X, hw_fn(X)[..., :m])
    st = k.mismatch
    assert st.gbar_grid is not None and st.gbar_grid.shape == (B, len(tab), m)
    assert st.shared_mean(st.inputs(tab.grid)) is not None  # the fast path applies to the default RBF mismatch GP
    slow = st.mean(tab.grid.expand(B, *tab.grid.shape), None)
    torch.testing.assert_close(st.gbar_grid, slow, rtol=1e-9, atol=1e-10)


def test_table_lengthscale_floor_keeps_the_covariance_exact():
    """Fallers share DoG 0 while walkers score ~100: at a lengthscale far below the DoG spread the
    distances lose every digit; the default base kernel stops at MIN_LENGTHSCALE of the spread,
    where the covariance equals the exact one and factorises."""
    g = torch.Generator().manual_seed(0)
    n = 40
    grid = torch.rand(n, 3, generator=g, dtype=torch.float64)
    dog = torch.where(
        torch.rand(n, generator=g) < 0.4,
        torch.zeros(n, dtype=torch.float64),
        80 + 30 * torch.rand(n, generator=g, dtype=torch.float64),
    )
    other = torch.rand(n, generator=g, dtype=torch.float64) * 3
    table = FeatureTable(grid, torch.stack([dog, other], -1))
    k = DoGKernel(table).double()
    k.base_kernel.raw_lengthscale.data.fill_(-1e3)  # as far down as a fit can push it
    ls = k.base_kernel.lengthscale.detach().reshape(-1)
    std = table.values.std(0)
    assert torch.all(ls >= dk.MIN_LENGTHSCALE * std * (1 - 1e-6))
    K = k(grid, grid).to_dense().detach()
    z = table.values / ls
    exact = torch.exp(-0.5 * (z[:, None, :] - z[None, :, :]).square().sum(-1))
    assert (K - exact).abs().max() < 1e-6
    torch.linalg.cholesky(K + 1e-6 * torch.eye(n, dtype=K.dtype))
