"""The lockstep BO engine on a toy problem (no simulation): determinism, bookkeeping, errors."""

import numpy as np
import pytest
import torch

from dogbo.bo import acquisition, engine, methods
from dogbo.bo.methods.base import SettingData, TrialResult

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N, D, R = 400, 2, 4


def toy():
    g = torch.Generator().manual_seed(0)
    grid = torch.rand(N, D, generator=g, dtype=torch.float64)

    def cost(X):
        return 100 * (1 - torch.exp(-((X - 0.7) ** 2).sum(-1) / 0.08))

    def evaluate(X, seeds):
        c = cost(X)
        return TrialResult(cost=c, walked=c < 50, phi_hw=(100 - c).unsqueeze(-1) / 20)

    phi = ((100 - cost(grid)) / 10).unsqueeze(-1)
    return SettingData(grid=grid, phi_sim=phi, cost_sim=cost(grid), nruns=R), evaluate


@pytest.mark.parametrize("method", ["se", "dog", "adjusted_dog", "adjusted_dog_1d", "dogbo", "cost_prior", "random"])
def test_methods_run_and_are_reproducible(method):
    data, evaluate = toy()
    cfg = engine.EngineConfig(method=method, nruns=R, ntrials=6, seed=3)
    a = engine.run_setting(cfg, data, evaluate)
    b = engine.run_setting(cfg, data, evaluate)
    assert len(a) == R * 6
    cols = ["run", "trial", "grid_index", "cost", "best_cost"]
    assert a[cols].equals(b[cols])
    # no run evaluates a grid point twice; best cost is the running minimum
    assert (a.groupby("run").grid_index.nunique() == 6).all()
    for _, run in a.groupby("run"):
        assert np.array_equal(run.best_cost.to_numpy(), np.minimum.accumulate(run.cost.to_numpy()))
    assert a.walked_so_far.equals(a.best_cost < 50)


def test_the_recommended_method_is_the_chosen_adjusted_dog_variant_trial_for_trial():
    data, evaluate = toy()
    ours = engine.run_setting(engine.EngineConfig(method="dogbo", nruns=R, ntrials=6, seed=3), data, evaluate)
    chosen = {"mismatch_space": "phi", "mismatch_mean": "zero"}
    cfg = engine.EngineConfig(method="adjusted_dog", nruns=R, ntrials=6, seed=3, method_options=chosen)
    theirs = engine.run_setting(cfg, data, evaluate)
    cfg = engine.EngineConfig(method="adjusted_dog", nruns=R, ntrials=6, seed=3)
    reference = engine.run_setting(cfg, data, evaluate)
    cols = ["run", "trial", "grid_index", "cost"]
    assert ours[cols].equals(theirs[cols])
    assert not ours[cols].equals(reference[cols])  # the options make a difference the test can see


def test_bo_beats_random_on_toy():
    data, evaluate = toy()
    cfg = engine.EngineConfig(method="se", nruns=R, ntrials=12, seed=0)
    df = engine.run_setting(cfg, data, evaluate)
    final = df[df.trial == 12].best_cost.mean()
    rand = np.mean(
        [np.sort(data.cost_sim.numpy()[np.random.default_rng(s).choice(N, 12, replace=False)])[0] for s in range(200)]
    )
    assert final < rand


def test_random_search_is_uniform_over_the_unevaluated_points_and_seeded_per_run():
    data, evaluate = toy()
    cfg = engine.EngineConfig(method="random", nruns=R, ntrials=30, seed=3)
    a = engine.run_setting(cfg, data, evaluate)
    init = engine.initial_points(cfg, N)
    first = a[a.trial <= 2].pivot(index="run", columns="trial", values="grid_index").to_numpy()
    assert np.array_equal(first, init)  # the same random start as every other method
    assert (a.groupby("run").grid_index.nunique() == 30).all()
    # another seed gives other picks; fewer runs leave each run's picks as they were
    b = engine.run_setting(engine.EngineConfig(method="random", nruns=R, ntrials=30, seed=4), data, evaluate)
    pa, pb = (t[t.trial > 2].grid_index.to_numpy() for t in (a, b))
    assert np.abs(pa - pb).mean() > N / 10  # the picks themselves, not only the start, change
    data2 = SettingData(grid=data.grid, phi_sim=data.phi_sim, cost_sim=data.cost_sim, nruns=2)
    c = engine.run_setting(engine.EngineConfig(method="random", nruns=2, ntrials=30, seed=3), data2, evaluate)
    assert np.array_equal(c.grid_index.to_numpy(), a[a.run < 2].grid_index.to_numpy())
    # picks after the start spread over the whole grid: mean index near N/2, both halves hit
    later = a[a.trial > 2].grid_index.to_numpy()
    assert abs(later.mean() - N / 2) < 0.15 * N and (later < N / 2).mean() == pytest.approx(0.5, abs=0.15)


def test_initial_points_distinct_and_seeded():
    cfg = engine.EngineConfig(method="se", nruns=5, ntrials=3, ninit=2, seed=1)
    a, b = engine.initial_points(cfg, 50), engine.initial_points(cfg, 50)
    assert a.shape == (5, 2) and np.array_equal(a, b)
    assert all(len(set(row)) == 2 for row in a)


def test_run_seeds_are_the_references_or_start_where_asked():
    assert engine.run_seeds(engine.EngineConfig(method="se", nruns=50)).tolist() == list(range(1, 51))
    assert engine.run_seeds(engine.EngineConfig(method="se", nruns=3, seed=2)).tolist() == [2001, 2002, 2003]
    fresh = engine.EngineConfig(method="se", nruns=50, first_run_seed=101)
    assert engine.run_seeds(fresh).tolist() == list(range(101, 151))
    # the initial points are drawn per run seed: run 101's are not run 1's
    ref = engine.EngineConfig(method="se", nruns=50)
    assert not np.array_equal(engine.initial_points(fresh, 1000), engine.initial_points(ref, 1000))
    with pytest.raises(ValueError, match="first_run_seed must be >= 0"):
        engine.EngineConfig(method="se", first_run_seed=-1)


def test_errors():
    data, evaluate = toy()
    with pytest.raises(ValueError, match="unknown method 'bo'; allowed: se, dog"):
        methods.get("bo")
    assert methods.get("ite").name == "ite"
    with pytest.raises(ValueError, match="3 trials need as many grid points; the grid has 2"):
        engine.run_setting(
            engine.EngineConfig(method="se", nruns=R, ntrials=3),
            SettingData(grid=data.grid[:2], phi_sim=None, cost_sim=None, nruns=R),
            evaluate,
        )
    bad = SettingData(grid=data.grid.float(), phi_sim=data.phi_sim, cost_sim=data.cost_sim, nruns=R)
    with pytest.raises(ValueError, match="float64"):
        engine.run_setting(engine.EngineConfig(method="se", nruns=R, ntrials=3), bad, evaluate)
    empty = SettingData(grid=torch.zeros(0, D, dtype=torch.float64), phi_sim=None, cost_sim=None, nruns=R)
    with pytest.raises(ValueError, match="non-empty"):
        engine.run_setting(engine.EngineConfig(method="se", nruns=R, ntrials=3), empty, evaluate)
    with pytest.raises(ValueError, match="needs a simulated feature map"):
        engine.run_setting(
            engine.EngineConfig(method="dog", nruns=R, ntrials=3),
            SettingData(grid=data.grid, phi_sim=None, cost_sim=None, nruns=R),
            evaluate,
        )
    with pytest.raises(ValueError, match="ninit"):
        engine.EngineConfig(method="se", ntrials=1, ninit=2)


def test_marginal_posterior_matches_botorch():
    from botorch.models import SingleTaskGP

    g = torch.Generator().manual_seed(1)
    X = torch.rand(3, 7, D, generator=g, dtype=torch.float64)
    Y = torch.sin(5 * X).sum(-1, keepdim=True)
    model = SingleTaskGP(X, Y, outcome_transform=None).eval()
    cand = torch.rand(50, D, generator=g, dtype=torch.float64)
    mean, var = acquisition.marginal_posterior(model, cand.unsqueeze(0), chunk=16)
    post = model.posterior(cand.unsqueeze(-2).unsqueeze(-3).expand(50, 3, 1, D))
    assert torch.allclose(mean, post.mean.squeeze(-1).squeeze(-1).T, atol=1e-8)
    assert torch.allclose(var, post.variance.squeeze(-1).squeeze(-1).T, atol=1e-8)


def test_a_run_whose_covariance_is_not_definite_gets_jitter_and_the_others_are_untouched(caplog):
    """Duplicate training points with a noise below its bound (a fit can end at the bound;
    the raw value is not clipped) make one run's covariance indefinite in floating point: that
    run is factorised with jitter, the acquisition still answers, the other runs are unchanged."""
    from botorch.models import SingleTaskGP

    g = torch.Generator().manual_seed(3)
    X = torch.rand(3, 8, D, generator=g, dtype=torch.float64)
    X[1, 5] = X[1, 4]  # a duplicate in run 1
    Y = torch.sin(5 * X).sum(-1, keepdim=True)
    model = SingleTaskGP(X, Y, outcome_transform=None).eval()
    with torch.no_grad():
        model.likelihood.noise_covar.raw_noise[1] = -1e-9
    K = model.covar_module(X, X).to_dense() + torch.diag_embed(model.likelihood.noise.expand(3, 8))
    assert torch.linalg.cholesky_ex(K).info.tolist()[1] > 0  # the premise: run 1 does not factorise
    L = acquisition.stable_cholesky(K)
    torch.testing.assert_close(L[[0, 2]], torch.linalg.cholesky(K[[0, 2]]))
    torch.testing.assert_close(L[1] @ L[1].T, K[1], rtol=0, atol=1e-6)
    cand = torch.rand(40, D, generator=g, dtype=torch.float64)
    with caplog.at_level("WARNING", logger="dogbo.acquisition"):
        index, value = acquisition.maximize_discrete_log_ei(
            model, cand, torch.ones(3, 40, dtype=torch.bool), Y.squeeze(-1).max(-1).values
        )
    assert "runs [1] needed diagonal jitter" in caplog.text and torch.isfinite(value).all()
    with pytest.raises(ValueError, match=r"runs \[0, 1\] is not finite"):
        acquisition.stable_cholesky(torch.full((2, 3, 3), float("nan"), dtype=torch.float64))


@pytest.mark.parametrize("above_best", [0.0, 1.0, 40.0])  # 40: every EI underflows, only LogEI ranks
def test_pruned_acquisition_equals_brute_force(above_best):
    from botorch.models import SingleTaskGP

    g = torch.Generator().manual_seed(2)
    X = torch.rand(12, 9, D, generator=g, dtype=torch.float64)
    Y = torch.cos(4 * X).sum(-1, keepdim=True)
    model = SingleTaskGP(X, Y, outcome_transform=None).eval()
    cand = torch.rand(3000, D, generator=g, dtype=torch.float64)
    available = torch.rand(12, 3000, generator=g) > 0.3
    best = Y.squeeze(-1).max(-1).values + above_best
    idx, val = acquisition.maximize_discrete_log_ei(model, cand, available, best, chunk=700)
    mean, var = acquisition.marginal_posterior(model, cand.unsqueeze(0))
    brute = acquisition.log_expected_improvement(mean, var, best).masked_fill(~available, float("-inf"))
    assert torch.equal(idx, brute.argmax(-1))
    assert torch.allclose(val, brute.max(-1).values)
    assert available[torch.arange(12), idx].all()


@pytest.mark.parametrize("scaled", [False, True])
def test_shared_rbf_fast_path_equals_the_kernel(scaled):
    from botorch.models import SingleTaskGP
    from gpytorch.kernels import RBFKernel, ScaleKernel

    g = torch.Generator().manual_seed(4)
    X = torch.rand(5, 8, 6, generator=g, dtype=torch.float64)
    Y = torch.sin(3 * X).sum(-1, keepdim=True)
    base = RBFKernel(ard_num_dims=6, batch_shape=torch.Size([5]))
    base.lengthscale = 0.2 + torch.rand(5, 1, 6, generator=g, dtype=torch.float64)
    kernel = ScaleKernel(base, batch_shape=torch.Size([5])) if scaled else base
    if scaled:
        kernel.outputscale = 0.5 + torch.rand(5, generator=g, dtype=torch.float64)
    model = SingleTaskGP(X, Y, covar_module=kernel, outcome_transform=None).eval()
    cand = torch.rand(300, 6, generator=g, dtype=torch.float64)
    fast = acquisition.SharedRBF.of(model.covar_module, X)
    assert fast is not None
    torch.testing.assert_close(fast(cand), kernel(X, cand.unsqueeze(0)).to_dense(), rtol=1e-10, atol=1e-12)  # R x n x c
    mean, var = acquisition.marginal_posterior(model, cand.unsqueeze(0), chunk=64)
    post = model.posterior(cand.unsqueeze(-2).unsqueeze(-3).expand(300, 5, 1, 6))
    torch.testing.assert_close(mean, post.mean.squeeze(-1).squeeze(-1).T, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(var, post.variance.squeeze(-1).squeeze(-1).T, rtol=1e-6, atol=1e-8)
    slow_mean, slow_var = acquisition.marginal_posterior(model, cand.unsqueeze(0), chunk=64, fast_rbf=False)
    torch.testing.assert_close(mean, slow_mean, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(var, slow_var, rtol=1e-8, atol=1e-10)


def test_warm_start_begins_each_fit_at_the_last_fitted_hyperparameters():
    data, evaluate = toy()
    se = methods.get("se")(data)
    g = torch.Generator().manual_seed(5)
    X = data.grid[torch.randint(0, N, (R, 6), generator=g)]
    Y = torch.sin(4 * X).sum(-1, keepdim=True)
    available = torch.ones(R, N, dtype=torch.bool)
    costs = torch.zeros(R, 6, dtype=torch.float64)
    se.propose(X[:, :5], Y[:, :5], costs[:, :5], available, engine.ProposeOptions(warm_start=True))
    fitted = {n: p.clone() for n, p in se._fitted.items()}
    fresh = se.model(X, Y)
    se.warm_start(fresh)
    for name, p in fresh.named_parameters():
        assert torch.equal(p, fitted[name]), name
    cfg = dict(method="se", nruns=R, ntrials=6)
    cold = engine.run_setting(engine.EngineConfig(**cfg), data, evaluate)
    warm = engine.run_setting(engine.EngineConfig(**cfg, warm_start=True), data, evaluate)
    assert warm.fitted[warm.trial > 2].all() and len(warm) == len(cold)


def test_setting_key_of_older_settings_is_kept():
    import dataclasses
    import hashlib
    import json

    from dogbo import experiment

    s = experiment.Setting(method="se", perturbation=0.6, runs=10, trials=15)
    # the fields added later (warm_start, first_run_seed), at their defaults, are not in the key
    old = {k: v for k, v in dataclasses.asdict(s).items() if k not in ("warm_start", "first_run_seed")}
    assert s.key() == hashlib.sha256(json.dumps(old, sort_keys=True, default=str).encode()).hexdigest()[:16]
    assert s.key() == "d68e0f67f0c0d212"  # the key this setting's tables were written under
    assert dataclasses.replace(s, warm_start=True).key() != s.key()
    assert dataclasses.replace(s, first_run_seed=101).key() != s.key()
    # a method option added later, at its default, keeps the key too
    opts = (("episode_ratio", 1 / 6), ("learn_scale", False), ("scale", 10.0))
    a = experiment.Setting(method="adjusted_dog", perturbation=0.6, runs=10, trials=15, method_options=opts)
    with_default = tuple(sorted(opts + (("mismatch_mean", "constant"),)))
    assert dataclasses.replace(a, method_options=with_default).key() == a.key()
    assert dataclasses.replace(a, method_options=tuple(sorted(opts + (("mismatch_mean", "zero"),)))).key() != a.key()
    both = tuple(sorted(opts + (("mismatch_mean", "constant"), ("mismatch_space", "x"))))
    assert dataclasses.replace(a, method_options=both).key() == a.key()


def _random_trials(data, evaluate, n, seed):
    """``n`` distinct random grid points per run and their toy outcomes: ``(R x n x d, result)``."""
    g = torch.Generator().manual_seed(seed)
    idx = torch.stack([torch.randperm(N, generator=g)[:n] for _ in range(R)])
    X = data.grid[idx]
    return X, evaluate(X, None)


@pytest.mark.parametrize("name", ["dog", "adjusted_dog", "adjusted_dog_1d"])
def test_feature_kernel_fast_path_equals_the_kernel(name):
    """DoG kernels take the RBF fast path on their features: the same posterior and argmax."""
    data, evaluate = toy()
    method = methods.get(name)(data)
    X, res = _random_trials(data, evaluate, n=6, seed=5)
    if hasattr(method, "kernel"):  # give the mismatch GP hardware data, so ḡ differs per run
        for j in range(X.shape[1]):
            method.observe(
                X[:, j],
                TrialResult(cost=res.cost[:, j], walked=res.walked[:, j], phi_hw=res.phi_hw[:, j] * (1 + 0.2 * j)),
            )
    Y = ((50 - res.cost) / 25).unsqueeze(-1)
    model = method.model(X, Y)
    fast, _ = acquisition._fast_cross_covariance(model.covar_module, X)
    assert fast is not None
    model.eval()
    mean, var = acquisition.marginal_posterior(model, data.grid.unsqueeze(0), chunk=97)
    slow_mean, slow_var = acquisition.marginal_posterior(model, data.grid.unsqueeze(0), chunk=97, fast_rbf=False)
    torch.testing.assert_close(mean, slow_mean, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(var, slow_var, rtol=1e-7, atol=1e-9)
    available = torch.ones(R, N, dtype=torch.bool)
    best = Y.squeeze(-1).max(-1).values
    pick, _ = acquisition.maximize_discrete_log_ei(model, data.grid, available, best)
    pick_slow, _ = acquisition.maximize_discrete_log_ei(model, data.grid, available, best, fast_rbf=False)
    assert torch.equal(pick, pick_slow)


@pytest.mark.parametrize("name", ["dog", "adjusted_dog"])
def test_every_trial_fit_starts_from_the_defaults(name):
    """The adjusted kernel persists across trials (it holds the mismatch GP); its base kernel's
    hyperparameters must not: a new model starts where the first one did, not at the last fit."""
    from dogbo.gp import fit as gpfit

    data, evaluate = toy()
    method = methods.get(name)(data)
    X, res = _random_trials(data, evaluate, n=8, seed=7)
    if hasattr(method, "kernel"):
        method.observe(X[:, 0], TrialResult(cost=res.cost[:, 0], walked=res.walked[:, 0], phi_hw=res.phi_hw[:, 0]))
    Y = ((50 - res.cost) / 25).unsqueeze(-1)
    start = {n: p.detach().clone() for n, p in method.model(X, Y).named_parameters()}
    first = method.model(X, Y)
    assert gpfit.fit(first)
    moved = {n: p.detach().clone() for n, p in first.named_parameters()}
    assert any(not torch.equal(moved[n], start[n]) for n in start)
    again = dict(method.model(X, Y).named_parameters())
    for n, value in start.items():
        assert torch.equal(again[n].detach(), value), n


@pytest.mark.parametrize("name", ["dog", "cost_prior"])
def test_refit_gate_holds_back_each_run_on_its_own(name, monkeypatch):
    """The reference's gate is per run: a run whose own costs do not span more than 50 keeps the
    default hyperparameters although other runs of the batch are fitted."""
    from dogbo.bo.methods.base import ProposeOptions

    data, _ = toy()
    method = methods.get(name)(data)
    g = torch.Generator().manual_seed(2)
    idx = torch.stack([torch.randperm(N, generator=g)[:5] for _ in range(R)])
    X = data.grid[idx]
    costs = torch.full((R, 5), 98.0, dtype=torch.float64) - torch.rand(R, 5, generator=g, dtype=torch.float64)
    costs[0, 2] = 10.0  # only run 0 has seen a walker
    Y = ((50 - costs) / 25).unsqueeze(-1)
    defaults = {n: p.detach().clone() for n, p in method.model(X, Y).named_parameters()}
    seen = {}

    def keep(model):  # the proposal's model, after the fit
        seen.update({n: p.detach().clone() for n, p in model.named_parameters()})
        return torch.zeros(R, dtype=torch.long), None

    monkeypatch.setattr(acquisition, "maximize_discrete_log_ei", lambda model, *a, **k: keep(model))
    prop = method.propose(X, Y, costs, torch.ones(R, N, dtype=torch.bool), ProposeOptions())
    assert prop.fitted.tolist() == [True] + [False] * (R - 1)
    assert any(not torch.equal(seen[n][0], defaults[n][0]) for n in defaults)  # run 0 was fitted
    for n in defaults:
        assert torch.equal(seen[n][1:], defaults[n][1:]), n  # the others were not
    # with the gate off every run is fitted
    prop = method.propose(X, Y, costs, torch.ones(R, N, dtype=torch.bool), ProposeOptions(refit_gate=False))
    assert prop.fitted.all()
