"""dogbo-run end to end on a tiny map: a setting, a sweep through a real launcher, restarts."""

import json
import subprocess
import sys
import time

import pandas as pd
import pytest

from dogbo import experiment
from dogbo.maps import elites
from dogbo.maps import features as maps

TINY = [
    "controller=5d",
    "map.source=cache",
    "map.grid_size=24",
    "map.episode_s=0.5",
    "runs=2",
    "trials=3",
    "hardware_episode_s=0.5",
    "nthread=1",
]


def dogbo_run(tmp_path, *args, results=True):
    """``dogbo-run`` on the tiny map; ``results``: into ``tmp_path/results`` (else the default)."""
    flags = [a for a in args if a.startswith("-")]  # Hydra's flags (-m) go before the overrides
    overrides = [a for a in args if not a.startswith("-")]
    cmd = [
        sys.executable,
        "-m",
        "dogbo.apps.run",
        *flags,
        *TINY,
        f"map.cache_dir={tmp_path}/maps",
        *([f"results_dir={tmp_path}/results"] if results else []),
        *overrides,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)


def test_one_setting_writes_tidy_parquet(tmp_path):
    res = dogbo_run(tmp_path, "method=dog", "perturbation=0.2", f"hydra.run.dir={tmp_path}/out", results=False)
    assert res.returncode == 0, res.stderr[-3000:]
    files = list((tmp_path / "out" / "results").glob("*.parquet"))  # by default inside the run directory
    assert len(files) == 1
    df = pd.read_parquet(files[0])
    assert len(df) == 2 * 3
    for col in (
        "run",
        "trial",
        "cost",
        "best_cost",
        "walked",
        "x_0",
        "x_4",
        "phi_sim_0",
        "phi_hw_0",
        "fit_s",
        "acq_s",
        "eval_s",
        "perturbation",
        "controller",
        "method",
        "map_key",
        "method_options",
        "variant",
    ):
        assert col in df.columns, col
    assert (df.variant == "dog").all()  # the defaults: no options in the label
    # each run's own seed (its robot's draw) is kept; the setting's seed is beside it
    assert sorted(df.seed.unique()) == [1, 2] and (df.setting_seed == 0).all()
    assert df.platform.str.contains("numpy").all() and df.platform.str.contains("mujoco").all()
    assert (tmp_path / "out" / "result.json").exists()


def test_a_sweep_keeps_its_tables_in_the_sweep_dir_and_reuses_them(tmp_path):
    """``dogbo-run -m controller=5d method=se,dog runs=2 trials=3 hydra.sweep.dir=S``, then
    ``dogbo-report S``; the same sweep again reuses both tables and says so."""
    sweep = tmp_path / "S"
    args = ("-m", "controller=5d", "method=se,dog", "runs=2", "trials=3", f"hydra.sweep.dir={sweep}")
    res = dogbo_run(tmp_path, *args, results=False)
    assert res.returncode == 0, res.stderr[-3000:]
    tables = sorted((sweep / "results").glob("*.parquet"))
    assert [t.name.split("-")[0] for t in tables] == ["dog", "se"] and not (tmp_path / "results").exists()
    assert ": reused" not in res.stdout and "trial/s" in res.stderr  # Hydra logs to stdout, tqdm to stderr
    out = tmp_path / "report"
    res = subprocess.run(
        [sys.executable, "-m", "dogbo.apps.report", str(sweep), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    table = (out / "report.md").read_text()
    assert "| 5d | hardware | 0 | dog |" in table and "| 5d | hardware | 0 | se |" in table
    stamps = [t.stat().st_mtime_ns for t in tables]

    res = dogbo_run(tmp_path, *args, results=False)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count(": reused (finished earlier") == 2 and "trial/s" not in res.stderr  # no progress bar
    assert [t.stat().st_mtime_ns for t in tables] == stamps
    assert all(json.loads((sweep / job / "result.json").read_text())["reused"] for job in ("0", "1"))


def test_unknown_choices_fail_clearly(tmp_path):
    res = dogbo_run(tmp_path, "method=bogus", f"hydra.run.dir={tmp_path}/out")
    assert res.returncode != 0 and "adjusted_dog" in res.stderr  # Hydra lists the method choices
    res = dogbo_run(tmp_path, "method=ite", "elites.source=nowhere", f"hydra.run.dir={tmp_path}/out")
    assert res.returncode != 0 and "allowed: shipped, cache" in res.stderr


def test_ite_setting_builds_its_behaviour_map_and_runs(tmp_path):
    res = dogbo_run(
        tmp_path,
        "method=ite",
        "simulator=simple_gears",
        "elites.source=cache",
        f"elites.cache_dir={tmp_path}/elites",
        "elites.evaluations=120",
        "elites.init=60",
        "elites.batch_size=60",
        "elites.episode_s=1.5",
        f"hydra.run.dir={tmp_path}/out",
    )
    assert res.returncode == 0, res.stderr[-3000:]
    df = pd.read_parquet(next((tmp_path / "results").glob("ite-*.parquet")))
    assert len(df) == 2 * 3 and (df.method == "ite").all() and (df.simulator == "simple_gears").all()
    assert df.groupby("run").grid_index.nunique().eq(3).all()
    assert (df[df.trial == 1].grid_index == df[df.trial == 1].grid_index.iloc[0]).all()  # the map's best cell
    assert {"ucb_0", "prior_cost_0", "desc_0", "stopped"} <= set(df.columns)


def test_behaviour_map_for_another_controller_or_level_is_refused(tmp_path):
    spec = elites.EliteSpec("9d", "simple_gears", evaluations=120, init=120, batch_size=120, episode_s=1.5)
    emap = elites.build_elites(spec, tmp_path / "el", nthread=1, progress=False)
    with pytest.raises(ValueError, match="controller '9d', not '5d'"):
        experiment.run(
            experiment.Setting(method="ite", simulator="simple_gears", runs=2, trials=3), emap, tmp_path / "r"
        )
    with pytest.raises(ValueError, match="simulated on 'simple_gears'"):
        experiment.run(experiment.Setting(controller="9d", method="ite", runs=2, trials=3), emap, tmp_path / "r")
    with pytest.raises(ValueError, match="needs a simulated feature map"):
        experiment.run(
            experiment.Setting(controller="9d", method="dog", simulator="simple_gears", runs=2, trials=3),
            emap,
            tmp_path / "r",
        )


@pytest.mark.slow
def test_sweep_through_submitit_local_and_restart(tmp_path):
    sweep = [
        "-m",
        "method=se,adjusted_dog",
        "hydra/launcher=submitit_local",
        f"hydra.sweep.dir={tmp_path}/sweep",
        "hydra.launcher.timeout_min=10",
    ]
    res = dogbo_run(tmp_path, *sweep)
    assert res.returncode == 0, res.stderr[-3000:]
    files = sorted((tmp_path / "results").glob("*.parquet"))
    assert len(files) == 2
    stamps = [f.stat().st_mtime_ns for f in files]
    # a restarted sweep finds both settings done and redoes neither
    res = dogbo_run(tmp_path, *sweep[:-2], f"hydra.sweep.dir={tmp_path}/sweep2", "hydra.launcher.timeout_min=10")
    assert res.returncode == 0, res.stderr[-3000:]
    assert [f.stat().st_mtime_ns for f in sorted((tmp_path / "results").glob("*.parquet"))] == stamps


def test_finished_setting_is_not_rerun(tmp_path, monkeypatch):
    spec = maps.MapSpec(controller="5d", level="hardware", grid_size=16, episode_s=0.3)
    fmap = maps.build_map(spec, tmp_path / "maps", progress=False, nthread=1)
    setting = experiment.Setting(method="se", runs=2, trials=3, hardware_episode_s=0.3)
    path, first = experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    calls = []
    monkeypatch.setattr(experiment.engine, "run_setting", lambda *a, **k: calls.append(1))
    path2, again = experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    assert path2 == path and not calls
    pd.testing.assert_frame_equal(first, again)


def test_a_result_made_on_another_map_is_run_again(tmp_path, monkeypatch):
    spec = maps.MapSpec(controller="5d", level="hardware", grid_size=16, episode_s=0.3)
    fmap = maps.build_map(spec, tmp_path / "maps", progress=False, nthread=1)
    setting = experiment.Setting(method="se", runs=2, trials=3, hardware_episode_s=0.3)
    path, first = experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    old = first.assign(map_key="0123456789abcdef")  # as if made before the simulator changed
    old.to_parquet(path, index=False)
    path2, again = experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    assert path2 == path and (again["map_key"] == fmap.meta["key"]).all()
    pd.testing.assert_frame_equal(pd.read_parquet(path), again)
    pd.testing.assert_frame_equal(
        again.drop(columns=["wall_s", "fit_s", "acq_s", "eval_s"]),
        first.drop(columns=["wall_s", "fit_s", "acq_s", "eval_s"]),
    )  # same config, same numbers


def test_map_for_another_controller_is_refused(tmp_path):
    spec = maps.MapSpec(controller="9d", level="hardware", grid_size=16, episode_s=0.3)
    fmap = maps.build_map(spec, tmp_path / "maps", progress=False, nthread=1)
    with pytest.raises(ValueError, match="5d"):
        experiment.run(experiment.Setting(method="dog", runs=2, trials=3), fmap, tmp_path / "res")


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("perturbation", 1.5, "perturbation must be a fraction"),
        ("runs", 0, "runs must be a positive integer"),
        ("ninit", 5, "ninit"),
        ("features", "dog9", "allowed: dog, dog4"),
        ("controller", "7d", "allowed: 5d, 9d"),
        ("simulator", "moon", "hardware, simple_gears, no_boom"),
    ],
)
def test_bad_setting_fails_before_any_work(field, value, message):
    with pytest.raises(ValueError, match=message):
        experiment.Setting(**{field: value, "trials": 3}).check()


def test_killed_setting_resumes_from_its_journal(tmp_path, monkeypatch):
    """A setting killed at its third trial resumes: the two finished trials are not simulated again,
    and the table equals an uninterrupted run's (timings aside)."""
    spec = maps.MapSpec(controller="5d", level="hardware", grid_size=16, episode_s=0.3)
    fmap = maps.build_map(spec, tmp_path / "maps", progress=False, nthread=1)
    setting = experiment.Setting(method="adjusted_dog", runs=2, trials=4, hardware_episode_s=0.3, perturbation=0.2)
    _, full = experiment.run(setting, fmap, tmp_path / "full", nthread=1)

    real = experiment.rollout.simulate
    calls = []

    def killed_at_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("killed")
        time.sleep(0.5)  # the killed run's two trials cost at least 1 s of wall time
        return real(*args, **kwargs)

    monkeypatch.setattr(experiment.rollout, "simulate", killed_at_third)
    with pytest.raises(KeyboardInterrupt):
        experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    journals = list((tmp_path / "res").glob("*.journal.pt"))
    assert len(journals) == 1 and not list((tmp_path / "res").glob("*.parquet"))

    calls.clear()
    monkeypatch.setattr(experiment.rollout, "simulate", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    t0 = time.perf_counter()
    path, resumed = experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    resumed_s = time.perf_counter() - t0
    assert len(calls) == 2  # trials 3 and 4 only
    assert not journals[0].exists()  # results stored: the journal is gone
    timings = ["wall_s", "fit_s", "acq_s", "eval_s"]
    pd.testing.assert_frame_equal(resumed.drop(columns=timings), full.drop(columns=timings))
    # the table's wall time counts the killed run's journalled trials too, not only the resumed part
    assert resumed.wall_s.iloc[0] > resumed_s + 0.5


def test_journal_of_another_setting_or_changed_trial_is_not_replayed(tmp_path):
    import numpy as np
    import torch

    from dogbo.bo.methods.base import TrialResult
    from dogbo.results.journal import TrialJournal

    def evaluate(X, seeds):
        evaluated.append(X.clone())
        return TrialResult(cost=X.sum(-1), walked=X.sum(-1) < 1, phi_hw=X[:, :1])

    X1, X2, seeds = torch.rand(2, 3, dtype=torch.float64), torch.rand(2, 3, dtype=torch.float64), np.array([1, 2])
    evaluated = []
    j = TrialJournal(tmp_path / "j.pt", key="a")
    f = j.wrap(evaluate)
    f(X1, seeds), f(X2, seeds)
    assert len(evaluated) == 2 and len(TrialJournal(tmp_path / "j.pt", key="a")) == 2
    assert len(TrialJournal(tmp_path / "j.pt", key="b")) == 0  # another setting: ignored
    evaluated.clear()
    j2 = TrialJournal(tmp_path / "j.pt", key="a")
    g = j2.wrap(evaluate)
    r1 = g(X1, seeds)
    assert not evaluated and j2.replayed == 1 and torch.equal(r1.cost, X1.sum(-1))
    g(X1 + 0.1, seeds)  # the second trial differs (the code changed): evaluated, journal cut there
    assert len(evaluated) == 1 and len(j2) == 2
    assert torch.equal(TrialJournal(tmp_path / "j.pt", key="a").entries[1]["X"], X1 + 0.1)
    # the wall time survives the restart: a run that replays a trial journalled at 100 s of the
    # setting's cost has spent more than 100 s
    j3 = TrialJournal(tmp_path / "j.pt", key="a")
    j3.entries[0]["spent_s"] = 100.0
    h = j3.wrap(evaluate)
    assert j3.spent_s() < 100.0
    h(X1, seeds)
    assert 100.0 <= j3.spent_s() < 150.0
    h(X2, seeds)  # a new trial is journalled with the setting's whole cost so far
    assert j3.replayed == 1 and torch.equal(j3.entries[1]["X"], X2) and 100.0 <= j3.entries[1]["spent_s"] < 150.0
    (tmp_path / "j.pt").write_bytes(b"torn")
    assert len(TrialJournal(tmp_path / "j.pt", key="a")) == 0  # unreadable: started afresh


def test_a_fresh_draw_of_robots_is_its_own_setting(tmp_path):
    """``first_run_seed=101``: the runs (and their robots) are seeded 101, 102, ...; the table is
    another setting's, and the default setting keeps the key its tables were written under."""
    spec = maps.MapSpec(controller="5d", level="hardware", grid_size=16, episode_s=0.3)
    fmap = maps.build_map(spec, tmp_path / "maps", progress=False, nthread=1)
    base = experiment.Setting(method="random", runs=2, trials=2, hardware_episode_s=0.3, perturbation=0.6)
    fresh = experiment.Setting(**{**base.__dict__, "first_run_seed": 101})
    _, a = experiment.run(base, fmap, tmp_path / "res", nthread=1)
    _, b = experiment.run(fresh, fmap, tmp_path / "res", nthread=1)
    assert sorted(a.seed.unique()) == [1, 2] and sorted(b.seed.unique()) == [101, 102]
    assert base.key() != fresh.key() and len(list((tmp_path / "res").glob("*.parquet"))) == 2
    assert experiment.Setting(method="dog", perturbation=0.6, runs=50, trials=20).key() == "3c5fe2b3fa8071a7"
