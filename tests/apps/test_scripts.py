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
    res = run_sim(tmp_path, "duration_s=1.0", "level=no_boom")
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads((tmp_path / "outcome.json").read_text())
    assert out["status"] == "walked" and out["level"] == "no_boom"
    assert out["duration_s"] == 1.0 and out["distance_m"] > 0.5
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


def _probe_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("probe_sensing_delay", SCRIPTS / "probe_sensing_delay.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sensing_delay_probe_delays_the_state_and_the_spring_deflection():
    import dataclasses

    from dogbo.sim.robot import PlanarState

    probe = _probe_module()

    class Recorder:
        def __init__(self):
            self.seen = []

        def control(self, s):
            self.seen.append(s)
            return np.zeros(1)

        def select(self, keep):
            pass

    def state(k, nsim=3):
        rows = np.arange(nsim, dtype=float)[:, None]
        one = {
            f.name: np.full(nsim, 100.0 * k + i)
            for i, f in enumerate(dataclasses.fields(PlanarState))
            if f.name in ("x", "z", "pitch", "xd", "zd", "pitchd")
        }
        legs = {
            f.name: 100.0 * k + 10 * (i + 1) + rows + np.array([0.0, 0.5])
            for i, f in enumerate(dataclasses.fields(PlanarState))
            if f.name not in one
        }
        return PlanarState(**one, **legs)

    rec = Recorder()
    ctrl = probe.DelayedSensing(rec, gait=2, loop=1)
    states = [state(k) for k in range(6)]
    for s in states:
        ctrl.control(s)
    for k, got in enumerate(rec.seen):
        seen, then = states[max(0, k - 2)], states[max(0, k - 1)]
        np.testing.assert_array_equal(got.pitch, seen.pitch)  # the gait sees k - 2
        np.testing.assert_array_equal(got.thigh, seen.thigh)
        np.testing.assert_array_equal(got.rotor_a - got.thigh, then.rotor_a - then.thigh)  # loop: k - 1
        np.testing.assert_allclose(got.rotor_bd - got.thighd - got.kneed, then.rotor_bd - then.thighd - then.kneed)
    # dropping a simulation drops it from the history too
    keep = np.array([True, False, True])
    ctrl.select(keep)
    ctrl.control(PlanarState(**{f.name: getattr(states[0], f.name)[keep] for f in dataclasses.fields(PlanarState)}))
    np.testing.assert_array_equal(rec.seen[-1].pitch, states[4].pitch[keep])


def test_sensing_delay_probe_script_runs(tmp_path):
    data = script_json(
        tmp_path,
        "probe_sensing_delay.py",
        "--n",
        "16",
        "--episode",
        "0.3",
        "--settings",
        "0:0",
        "0:2",
        "--gains",
        "20:0.26",
        "--nthread",
        "1",
    )
    assert (data["torque_loop_kp"], data["torque_loop_kd"]) == (20.0, 0.26)
    rows = data["rows"]
    assert [(r["level"], r["gait_delay_ms"], r["loop_delay_ms"]) for r in rows] == [
        ("simple_gears", 0, 0),
        ("hardware", 0, 0),
        ("hardware", 0, 2),
    ]
    assert all(0.0 <= r["walk_fraction"] <= 1.0 for r in rows)
    for args, message in (
        (["--settings", "1"], "GAIT:LOOP"),
        (["--settings", "0:-1"], "must be >= 0"),
        (["--gains", "20"], "KP:KD"),
        (["--n", "4"], "--n must be at least 16"),
    ):
        bad = run_script("probe_sensing_delay.py", *args)
        assert bad.returncode != 0 and message in bad.stderr, (args, bad.stderr[-500:])


def test_sensing_delay_probe_restores_the_torque_loop_gains():
    from dogbo.sim.controllers import legs

    probe = _probe_module()
    before = legs.TORQUE_LOOP_KP, legs.TORQUE_LOOP_KD
    X = registry.space("5d").nominal_free()[None]
    slow = probe.simulate("hardware", X, episode_s=0.3, nthread=1, gains=(0.0, 0.0))
    assert (legs.TORQUE_LOOP_KP, legs.TORQUE_LOOP_KD) == before
    plain = probe.simulate("hardware", X, episode_s=0.3, nthread=1)
    np.testing.assert_array_equal(
        plain.dog, rollout.simulate("hardware", "5d", X, duration_s=0.3, nthread=1).outcome.dog
    )
    assert not np.array_equal(slow.distance_m, plain.distance_m)  # the gains were in effect
