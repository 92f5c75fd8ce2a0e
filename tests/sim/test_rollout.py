import dataclasses

import mujoco
import numpy as np
import pytest

from dogbo.sim import rollout as R
from dogbo.sim import start
from dogbo.sim.controllers import registry
from dogbo.sim.robot import LEVELS

NOMINAL = registry.space("5d").nominal_free()


@pytest.mark.parametrize("level", LEVELS)
def test_nominal_walks_short(level):
    r = R.simulate(level, "5d", NOMINAL[None], duration_s=3.0)
    o = r.outcome
    assert o.status[0] == "walked", r.fall_reason
    assert 0.5 < o.mean_speed[0] < 1.3  # from rest: the first second is the start-up
    assert o.n_steps[0] >= 6
    assert o.dog[0] > 10


@pytest.mark.slow
@pytest.mark.parametrize("level", LEVELS)
def test_nominal_walks_30s(level):
    r = R.simulate(level, "5d", NOMINAL[None], duration_s=R.HARDWARE_EPISODE_S)
    o = r.outcome
    assert o.status[0] == "walked", r.fall_reason
    after_start = r.signals.com_vx[0, int(5.0 / r.signals.dt) :]
    assert 0.9 < np.mean(after_start) < 1.1
    assert o.cost[0] < 50


@pytest.mark.slow
def test_nominal_walks_30s_perturbed_20():
    n = 20
    r = R.simulate(
        "hardware", "5d", np.tile(NOMINAL, (n, 1)), duration_s=R.HARDWARE_EPISODE_S, perturbation=0.2, seeds=range(n)
    )
    assert r.outcome.walked.mean() >= 0.9, r.fall_reason


def test_batch_equals_one_at_a_time():
    sp = registry.space("5d")
    x = sp.from_unit(np.random.default_rng(3).random((4, 5)))
    x[0] = NOMINAL
    seeds = [11, 12, 13, 14]
    batch = R.simulate("hardware", "5d", x, duration_s=1.5, perturbation=0.4, seeds=seeds)
    for i in range(4):
        one = R.simulate("hardware", "5d", x[i : i + 1], duration_s=1.5, perturbation=0.4, seeds=seeds[i : i + 1])
        assert one.signals.n_valid[0] == batch.signals.n_valid[i]
        n = one.signals.n_valid[0]
        assert np.array_equal(one.signals.com_x[0, :n], batch.signals.com_x[i, :n])
        assert np.array_equal(one.signals.foot_z[0, :n], batch.signals.foot_z[i, :n])
        assert one.outcome.status[0] == batch.outcome.status[i]
        assert one.outcome.dog[0] == batch.outcome.dog[i]


def test_same_seed_same_numbers():
    x = np.tile(NOMINAL, (2, 1))
    a = R.simulate("hardware", "5d", x, duration_s=1.0, perturbation=0.6, seeds=[5, 6])
    b = R.simulate("hardware", "5d", x, duration_s=1.0, perturbation=0.6, seeds=[5, 6])
    assert np.array_equal(a.signals.com_x, b.signals.com_x, equal_nan=True)
    assert not np.array_equal(a.signals.com_x[0], a.signals.com_x[1], equal_nan=True)


def test_falls_end_early_and_cost_distance():
    x = NOMINAL.copy()
    x[1] = 0.7  # a very slow swing cannot keep up at 1 m/s
    r = R.simulate("hardware", "5d", x[None], duration_s=3.0)
    o = r.outcome
    assert o.status[0] == "fell" and r.fall_reason[0] != ""
    assert o.duration_s[0] < 3.0
    assert o.cost[0] == pytest.approx(100 - o.distance_m[0])
    assert r.sim_steps < 3000


def test_unstable_simulation_is_diverged_not_an_exception():
    robot = R.get_robot("no_boom")
    m = robot.model.__copy__()
    m.tendon_stiffness[:] = 1e9  # far beyond the explicit stability limit of a 1 ms step
    unstable = dataclasses.replace(robot, model=m)
    r = R.simulate(unstable, "5d", np.tile(NOMINAL, (2, 1)), duration_s=2.0)
    assert list(r.outcome.status) == ["diverged", "diverged"]
    assert np.all(r.outcome.cost >= 50)


def test_bad_input():
    with pytest.raises(ValueError, match="hardware, simple_gears, no_boom"):
        R.simulate("sim", "5d", NOMINAL[None])
    with pytest.raises(ValueError, match="allowed: 5d, 9d"):
        R.simulate("hardware", "50x", NOMINAL[None])
    with pytest.raises(ValueError, match="takes 5 parameters"):
        R.simulate("hardware", "5d", np.zeros((1, 4)))
    x = NOMINAL.copy()
    x[0] = 2.0
    with pytest.raises(ValueError, match=r"k_placement = 2 .*\[0, 1\]"):
        R.simulate("hardware", "5d", x[None])
    with pytest.raises(ValueError, match="one seed per simulation"):
        R.simulate("hardware", "5d", NOMINAL[None], seeds=[1, 2])
    with pytest.raises(ValueError, match="duration"):
        R.simulate("hardware", "5d", NOMINAL[None], duration_s=-1)


@pytest.mark.parametrize("level", LEVELS)
def test_initial_state_at_rest_as_the_reference(level):
    robot = R.get_robot(level)
    q1, v1 = R.initial_state(robot)
    q2, v2 = R.initial_state(robot)
    assert np.array_equal(q1, q2) and np.array_equal(v1, v2)
    assert not v1.any()  # at rest
    st = robot.planar(q1[None], v1[None])
    assert st.z[0] == pytest.approx(start.START_HIP_HEIGHT_M)
    assert st.pitch[0] == 0
    # springs unloaded: motor angles equal the link angles they drive
    assert np.allclose(st.rotor_a, st.thigh) and np.allclose(st.rotor_b, st.thigh + st.knee)
    # legs vertical, left foot on the ground, right foot in the air; CoM at the reference's 0.94 m
    d = mujoco.MjData(robot.model)
    d.qpos[:] = q1
    mujoco.mj_forward(robot.model, d)
    feet = [d.site(f"foot_{s}").xpos for s in ("left", "right")]
    assert abs(feet[0][2] - 0.02) < 0.02 and feet[1][2] > 0.05
    assert d.subtree_com[robot.model.body("torso").id][2] == pytest.approx(0.94, abs=0.01)
