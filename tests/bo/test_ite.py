"""IT&E's M-BOA in the lockstep engine, on a synthetic behaviour map (no simulation)."""

import math

import numpy as np
import pytest
import torch

from dogbo.bo import engine, methods
from dogbo.bo.methods.base import ProposeOptions, SettingData, TrialResult, cost_to_y

pytestmark = pytest.mark.usefixtures("one_torch_thread")

M, D, K, R = 300, 5, 3, 4


def behaviour_map(shift=0.0):
    """Elites with a 3-D descriptor; the simulated cost is low near b = (0.7, 0.3, 0.5); the
    "hardware" optimum is shifted by ``shift`` in descriptor space."""
    g = torch.Generator().manual_seed(1)
    grid = torch.rand(M, D, generator=g, dtype=torch.float64)
    desc = torch.rand(M, K, generator=g, dtype=torch.float64)
    target = torch.tensor([0.7, 0.3, 0.5], dtype=torch.float64)

    def cost_of(b, t):
        return 100 * (1 - torch.exp(-((b - t) ** 2).sum(-1) / 0.05))

    sim_cost = cost_of(desc, target)
    lookup = {tuple(x.tolist()): i for i, x in enumerate(grid)}

    def evaluate(X, seeds):
        rows = torch.tensor([lookup[tuple(x.tolist())] for x in X])
        c = cost_of(desc[rows], target + shift)
        return TrialResult(cost=c, walked=c < 50)

    return SettingData(grid=grid, phi_sim=None, cost_sim=sim_cost, nruns=R, descriptor=desc), evaluate


def matern52(a, b, ls):
    r = torch.cdist(a, b) / ls
    return (1 + math.sqrt(5) * r + 5 / 3 * r**2) * torch.exp(-math.sqrt(5) * r)


def test_first_trial_is_the_best_cell_and_no_cell_is_tried_twice():
    data, evaluate = behaviour_map(shift=0.25)
    df = engine.run_setting(engine.EngineConfig(method="ite", nruns=R, ntrials=12), data, evaluate)
    first = df[df.trial == 1]
    assert (first.grid_index == int(data.cost_sim.argmin())).all()  # no random initial trials
    assert df.groupby("run").grid_index.nunique().eq(12).all()
    assert not df.fitted.any() and not df.stopped.any()
    assert {"ucb_0", "prior_cost_0", "desc_0", "desc_2"} <= set(df.columns)
    np.testing.assert_allclose(df.prior_cost_0, data.cost_sim[df.grid_index].numpy())


def test_posterior_is_cullys_closed_form():
    data, evaluate = behaviour_map()
    ite = methods.get("ite")(data)
    g = torch.Generator().manual_seed(3)
    idx = torch.randint(0, M, (R, 6), generator=g)
    X = data.grid[idx]
    y = cost_to_y(evaluate(X.reshape(-1, D), None).cost).reshape(R, 6) + 0.1 * torch.randn(
        R, 6, generator=g, dtype=torch.float64
    )
    available = torch.ones(R, M, dtype=torch.bool)
    prop = ite.propose(X, y.unsqueeze(-1), None, available, ProposeOptions())
    prior = cost_to_y(data.cost_sim)
    B = data.descriptor
    for r in range(R):
        Kxx = matern52(B[idx[r]], B[idx[r]], 0.4) + 1e-3 * torch.eye(6, dtype=torch.float64)
        k = matern52(B, B[idx[r]], 0.4)
        mu = prior + k @ torch.linalg.solve(Kxx, y[r] - prior[idx[r]])
        var = 1 - (k * torch.linalg.solve(Kxx, k.T).T).sum(-1)
        ucb = mu + 0.05 * var.clamp_min(0).sqrt()
        assert int(prop.index[r]) == int(ucb.argmax())
        assert float(ite.trace()["ucb"][r]) == pytest.approx(float(ucb.max()), rel=1e-6)


def test_the_map_guides_the_search_when_simulation_is_right():
    data, evaluate = behaviour_map(shift=0.0)
    df = engine.run_setting(engine.EngineConfig(method="ite", nruns=R, ntrials=3), data, evaluate)
    assert df[df.trial == 1].walked.all()  # the map's best cell walks on "hardware" at once


def test_stopping_rule_stops_runs_and_keeps_their_best():
    data, evaluate = behaviour_map(shift=0.1)
    cfg = engine.EngineConfig(method="ite", nruns=R, ntrials=15, method_options={"stop_rule": True})
    seen = []
    df = engine.run_setting(cfg, data, lambda X, s: (seen.append(len(X)), evaluate(X, s))[1])
    assert df.stopped.any(), "no run reached 0.9 x its best prediction in 15 trials"
    stopped = df[df.stopped]
    assert stopped.cost.isna().all() and (stopped.grid_index == -1).all() and stopped.x_0.isna().all()
    assert stopped.best_cost.notna().all()
    for _, part in df.groupby("run"):
        flags = part.sort_values("trial").stopped.to_numpy()
        assert np.all(np.diff(flags.astype(int)) >= 0)  # once stopped, stopped for good
        assert part.best_cost.is_monotonic_decreasing
    assert seen == [
        int((~df[df.trial == t].stopped).sum()) for t in sorted(df.trial.unique()) if (~df[df.trial == t].stopped).any()
    ]  # only running runs reach the hardware
    same = engine.run_setting(cfg, data, evaluate)
    timing = ["fit_s", "acq_s", "eval_s"]
    assert df.drop(columns=timing).equals(same.drop(columns=timing))


def test_bad_maps_and_options_are_refused():
    data, _ = behaviour_map()
    ite = methods.get("ite")
    with pytest.raises(ValueError, match="behaviour descriptors"):
        ite(SettingData(grid=data.grid, phi_sim=None, cost_sim=data.cost_sim, nruns=R))
    with pytest.raises(ValueError, match="normalised to \\[0, 1\\]"):
        ite(SettingData(grid=data.grid, phi_sim=None, cost_sim=data.cost_sim, nruns=R, descriptor=data.descriptor * 3))
    with pytest.raises(ValueError, match="at least 2 filled cells"):
        ite(
            SettingData(
                grid=data.grid[:1], phi_sim=None, cost_sim=data.cost_sim[:1], nruns=R, descriptor=data.descriptor[:1]
            )
        )
    with pytest.raises(ValueError, match="lengthscale must be a finite positive"):
        ite(data, lengthscale=0)
    with pytest.raises(ValueError, match="stop_ratio must lie in"):
        ite(data, stop_ratio=1.5)
    with pytest.raises(ValueError, match="no option\\(s\\) \\['beta'\\]; allowed: kappa, lengthscale"):
        methods.create("ite", data, {"beta": 2})
    with pytest.raises(ValueError, match="'se' takes no options \\['kappa'\\]"):
        methods.create("se", data, {"kappa": 1})
