import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dogbo.sim import rollout, viz
from dogbo.sim.controllers import registry

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def run_sim(tmp_path, *overrides):
    return subprocess.run(
        [sys.executable, "-m", "dogbo.apps.sim", f"hydra.run.dir={tmp_path}", *overrides],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_dogbo_sim_writes_outcome_and_pictures(tmp_path):
    res = run_sim(tmp_path, "duration_s=2.0", "level=no_boom")
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads((tmp_path / "outcome.json").read_text())
    assert out["status"] == "walked" and out["level"] == "no_boom"
    assert out["duration_s"] == 2.0 and out["distance_m"] > 0.5  # from rest: about 0.2 m in the first second
    assert set(out["params"]) == set(registry.space("5d").free)
    for name in ("gait.png", "robot.png"):
        assert (tmp_path / name).stat().st_size > 10_000


@pytest.mark.parametrize("controller,level,nparams", [("9d", "no_boom", 9), ("50d", "hardware", 50)])
def test_dogbo_sim_takes_the_controller_group(tmp_path, controller, level, nparams):
    """docs/simulation.md's ``dogbo-sim level=no_boom controller=9d``, and the 50-D VNMC."""
    res = run_sim(tmp_path, f"level={level}", f"controller={controller}", "duration_s=0.5", "render=false")
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads((tmp_path / "outcome.json").read_text())
    assert (out["controller"], out["level"], out["duration_s"]) == (controller, level, 0.5)
    assert list(out["params"]) == list(registry.space(controller).free) and len(out["params"]) == nparams
    assert out["status"] == "walked" and (tmp_path / "gait.png").stat().st_size > 10_000


def test_dogbo_sim_bad_level_names_choices(tmp_path):
    res = run_sim(tmp_path, "level=moon", "render=false")
    assert res.returncode != 0
    assert "hardware, simple_gears, no_boom" in res.stderr


def test_stick_figure_fallback(tmp_path, monkeypatch):
    robot = rollout.get_robot("hardware")
    r = rollout.simulate(robot, "5d", registry.space("5d").nominal_free()[None], duration_s=0.3, keep_qpos_every=50)
    assert r.qpos.shape == (1, 7, robot.nq) and np.isfinite(r.qpos).all()

    def no_gl(*args, **kwargs):
        raise RuntimeError("no OpenGL context")

    monkeypatch.setattr(viz, "render_frames", no_gl)
    path = viz.robot_strip(robot, r.qpos[0], tmp_path / "strip.png")
    assert path.stat().st_size > 5_000


def run_elites(tmp_path, *overrides):
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "dogbo.apps.elites",
            f"hydra.run.dir={tmp_path}/out",
            f"cache_dir={tmp_path}/cache",
            "simulator=simple_gears",
            "evaluations=120",
            "init=60",
            "batch_size=60",
            "episode_s=1.5",
            "nthread=1",
            *overrides,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_dogbo_elites_builds_exports_and_plots(tmp_path):
    res = run_elites(tmp_path, f"export={tmp_path}/exported", "descriptor.bins.speed=5")
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads((tmp_path / "out" / "elites.json").read_text())
    assert out["filled"] > 5 and out["spec"]["bins"] == [10, 5, 10]
    assert (tmp_path / "out" / "elites.png").stat().st_size > 10_000
    assert (tmp_path / "exported" / "elites_5d_simple_gears.parquet").is_file()


def test_dogbo_elites_unknown_descriptor_is_named(tmp_path):
    res = run_elites(tmp_path, "+descriptor.ranges.duty=[0.4,0.7]")
    assert res.returncode != 0 and "unknown ['duty']" in res.stderr


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPTS / name), *args], capture_output=True, text=True, timeout=300)


def script_json(tmp_path, name: str, *args: str) -> dict:
    """Run ``scripts/name`` with ``args`` and ``--out``; the JSON it wrote."""
    out = tmp_path / "out.json"
    res = run_script(name, *args, "--out", str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(out.read_text())


def test_robot_difficulty_script_simulates_the_runs_robots(tmp_path):
    data = script_json(
        tmp_path,
        "robot_difficulty.py",
        "--runs",
        "0",
        "4",
        "--n",
        "6",
        "--episode",
        "0.3",
        "--nthread",
        "1",
        "--setting-seed",
        "2",
    )
    assert [r["seed"] for r in data["robots"].values()] == [2001, 2005]  # engine.run_seeds of seed 2
    assert len(data["bins"]) == 5 and all(0.0 <= r["walked"] <= 1.0 for r in data["robots"].values())
    bad = run_script("robot_difficulty.py", "--runs", "0", "--n", "0")
    assert bad.returncode != 0 and "--n must be in 1..20000" in bad.stderr
    bad = run_script("robot_difficulty.py", "--runs", "0", "--nthread", "0")
    assert bad.returncode != 0 and "--nthread must be at least 1" in bad.stderr
