"""The figures' sweeps: the grids sweeper, the experiment configs and a killed figure sweep."""

import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException

from hydra_plugins.dogbo_grids.grids_sweeper import grid_jobs, select_jobs
from tests.apps.test_run_app import TINY

TIMINGS = ["wall_s", "fit_s", "acq_s", "eval_s"]


@pytest.fixture
def parser():
    return OverridesParser.create()


def test_grids_are_a_union_of_products_without_repeats(parser):
    grids = [{"a": "1,2", "b": "x", "c": [3, 4]}, {"a": 1, "b": "x", "c": 3}, {"a": 9, "b": "y"}]
    jobs = grid_jobs(parser, grids, [])
    assert jobs == [
        ["a=1", "b=x", "c=3"],
        ["a=1", "b=x", "c=4"],
        ["a=2", "b=x", "c=3"],
        ["a=2", "b=x", "c=4"],
        ["a=9", "b=y"],
    ]


def test_command_line_overrides_replace_grid_values_in_every_grid(parser):
    grids = [{"method": "se,dog", "trials": 20}, {"method": "dog", "trials": 30}]
    jobs = grid_jobs(parser, grids, ["method=se", "runs=5", "+experiment=figure2"])
    assert jobs == [
        ["method=se", "trials=20", "runs=5", "+experiment=figure2"],
        ["method=se", "trials=30", "runs=5", "+experiment=figure2"],
    ]


@pytest.mark.parametrize(
    "grids, message",
    [
        ([], "grids is empty"),
        (["controller=5d"], "grids[0] must be a non-empty mapping"),
        ([{}], "grids[0] must be a non-empty mapping"),
        ([{"x": "interval(0,1)"}], "takes lists and ranges"),
    ],
)
def test_bad_grids_fail_clearly(parser, grids, message):
    with pytest.raises(HydraException, match=message.replace("[", r"\[").replace("(", r"\(")):
        grid_jobs(parser, grids, [])


def dry_run(tmp_path, *overrides):
    cmd = [sys.executable, "-m", "dogbo.apps.run", "-m", *overrides, "hydra.sweeper.dry_run=true"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    return [line.split(" ", 1)[1].split() for line in res.stdout.splitlines() if line.startswith("#")]


def test_figure2_is_the_papers_grid(tmp_path):
    jobs = [dict(o.split("=", 1) for o in job) for job in dry_run(tmp_path, "+experiment=figure2")]
    cells = {(j["controller"], float(j["perturbation"]), j["trials"]) for j in jobs}
    assert cells == {
        *((c, p, "20") for c in ("5d", "9d") for p in (0.0, 0.2, 0.4, 0.6)),
        *(("50d", p, "30") for p in (0.0, 0.2, 0.4, 0.5)),
    }
    perturbed = [j for j in jobs if float(j["perturbation"]) > 0]
    methods = {"se", "dog", "adjusted_dog", "dogbo", "random"}
    assert len(perturbed) == 9 * 5 and {j["method"] for j in perturbed} == methods
    assert {j["method"] for j in jobs if float(j["perturbation"]) == 0} == {"dog"}
    assert {j["map.source"] for j in jobs if j["controller"] == "5d"} == {"shipped"}


def test_figure3_is_the_papers_grid(tmp_path):
    jobs = [dict(o.split("=", 1) for o in job) for job in dry_run(tmp_path, "+experiment=figure3")]
    assert {(j["simulator"], j["method"]) for j in jobs} == {
        (s, m)
        for s in ("simple_gears", "no_boom")
        for m in ("adjusted_dog", "dogbo", "ite", "cost_prior", "se", "random")
    }


def test_the_confirmation_draw_runs_the_goals_cells_on_fresh_robots(tmp_path):
    from dogbo.results import claims

    jobs = [dict(o.split("=", 1) for o in job) for job in dry_run(tmp_path, "+experiment=confirm")]
    cells = {(j["controller"], j.get("simulator", "hardware"), float(j["perturbation"]), j["method"]) for j in jobs}
    goals = {(c, s, p) for _, c, s, p, _ in claims.GOALS}
    assert {c[:3] for c in cells} == goals
    for c, s, p in goals:  # the recommended method, SE and the reference protocol in every cell
        assert {"dogbo", "se", "adjusted_dog"} <= {m for c2, s2, p2, m in cells if (c2, s2, p2) == (c, s, p)}
    assert all((c, s, p, "dog") in cells for c, s, p in goals if s == "hardware")
    under_modelled = [j for j in jobs if j.get("simulator") in ("simple_gears", "no_boom")]
    assert {j["trials"] for j in under_modelled} == {"50"} and {j["controller"] for j in under_modelled} == {"50d"}


def sweep(tmp_path, name):
    """A tiny figure 2: the 5-D controller only, two methods, two perturbations, tiny maps and
    episodes; its tables go to ``tmp_path/name/results``."""
    return [
        sys.executable,
        "-m",
        "dogbo.apps.run",
        "-m",
        "+experiment=figure2",
        *TINY,
        f"map.cache_dir={tmp_path}/maps",
        "method=dog,random",
        "perturbation=0.2,0.6",
        f"hydra.sweep.dir={tmp_path}/{name}",
    ]


def tables(results):
    return {p.name: pd.read_parquet(p).drop(columns=TIMINGS) for p in sorted(results.glob("*.parquet"))}


def test_a_killed_figure_sweep_restarted_gives_the_uninterrupted_tables(tmp_path):
    full = subprocess.run(sweep(tmp_path, "full"), capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert full.returncode == 0, full.stderr[-3000:]
    expected = tables(tmp_path / "full" / "results")
    assert len(expected) == 4  # {dog, random} x {0.2, 0.6}

    results = tmp_path / "killed" / "results"
    proc = subprocess.Popen(
        sweep(tmp_path, "killed"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path
    )
    deadline = time.monotonic() + 600
    while proc.poll() is None and len(list(results.glob("*.parquet"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_at_kill = len(list(results.glob("*.parquet")))
    assert proc.returncode == -signal.SIGKILL and 2 <= done_at_kill < 4, "the sweep was not killed midway"

    again = subprocess.run(sweep(tmp_path, "killed"), capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count(": reused (finished earlier") >= done_at_kill  # finished settings are not redone
    got = tables(results)
    assert got.keys() == expected.keys()
    for name in expected:
        pd.testing.assert_frame_equal(got[name], expected[name])


def test_where_keeps_the_matching_jobs_and_refuses_unknown_keys(parser):
    jobs = grid_jobs(parser, [{"controller": "5d,9d", "perturbation": "0.0,0.2,0.6"}], [])
    assert select_jobs(jobs, {"controller": "5d", "perturbation": [0, 0.6]}) == [
        ["controller=5d", "perturbation=0.0"],
        ["controller=5d", "perturbation=0.6"],
    ]
    assert select_jobs(jobs, {}) == jobs
    # a dotted key arrives nested (+hydra.sweeper.where.method.options.scale=10)
    opts = grid_jobs(parser, [{"method": "dog", "method.options.scale": "10,20"}], [])
    assert select_jobs(opts, {"method": {"options": {"scale": 20}}}) == [["method=dog", "method.options.scale=20"]]
    flags = grid_jobs(parser, [{"learn": "false,true"}], [])  # Hydra writes a bool sweep as False / True
    assert select_jobs(flags, {"learn": False}) == [["learn=False"]]
    with pytest.raises(HydraException, match="matches none of the 6 jobs"):
        select_jobs(jobs, {"controller": "50d"})
    with pytest.raises(HydraException, match="no job sets \\['controler'\\]"):
        select_jobs(jobs, {"controler": "5d"})
