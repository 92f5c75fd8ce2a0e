import numpy as np
import pytest

from dogbo.sim import rollout as R
from dogbo.sim.controllers import registry
from dogbo.sim.controllers.vnmc import controller as C
from dogbo.sim.controllers.vnmc import geometry as G
from dogbo.sim.controllers.vnmc import muscle as mu
from dogbo.sim.controllers.vnmc import params as P

NOMINAL = np.ones(50)


def test_param_space():
    sp = registry.space("50d")
    assert sp.dim == 50 and len(set(sp.free)) == 50
    assert np.allclose(sp.bounds, [[0.75] * 50, [1.25] * 50])
    assert sum(P.GROUPS.values()) == 50
    u = np.random.default_rng(0).random((8, 50))
    assert np.allclose(sp.to_unit(sp.from_unit(u)), u)


def test_bad_multipliers():
    x = NOMINAL.copy()
    x[P.INDEX["alpha0"]] = 1.3
    with pytest.raises(ValueError, match=r"alpha0 = 1.3 .*\[0.75, 1.25\]"):
        R.simulate("no_boom", "50d", x[None], duration_s=0.1)
    with pytest.raises(ValueError, match="takes 50 parameters"):
        R.simulate("no_boom", "50d", np.ones((1, 49)), duration_s=0.1)
    with pytest.raises(ValueError, match="takes 50 parameters"):
        registry.space("50d").check(np.ones(51))
    with pytest.raises(ValueError, match="VNMController takes 50 multipliers"):
        C.VNMController(R.get_robot("no_boom"), np.ones((2, 5)))


def test_force_length_closed_form():
    l_opt = 0.1
    lce = np.linspace(0.3, 1.7, 50) * l_opt
    expect = np.exp(np.log(0.05) * np.abs((lce / l_opt - 1) / 0.56) ** 3)
    assert np.allclose(mu.force_length(lce, l_opt), expect)
    assert mu.force_length(l_opt, l_opt) == pytest.approx(1.0)
    assert mu.force_length(l_opt * 1.56, l_opt) == pytest.approx(0.05)
    assert mu.force_length(l_opt * 0.44, l_opt) == pytest.approx(0.05)


def test_force_velocity_closed_form():
    vmax, K, N = 12.0, 5.0, 1.5
    v = np.linspace(-12, 0, 25)
    assert np.allclose(mu.force_velocity(v), (vmax + v) / (vmax - K * v))
    v = np.linspace(0.01, 30, 25)
    assert np.allclose(mu.force_velocity(v), N + (N - 1) * (v - vmax) / (7.56 * K * v + vmax))
    assert mu.force_velocity(0.0) == pytest.approx(1.0)
    assert mu.force_velocity(-12.0) == pytest.approx(0.0)
    assert mu.force_velocity(1e9) == pytest.approx(mu.FV_MAX, rel=1e-6)
    # continuous at 0, monotone, and the inverse undoes it
    vv = np.linspace(-11.9, 40, 400)
    f = mu.force_velocity(vv)
    assert np.all(np.diff(f) > 0)
    assert np.allclose(mu.inverse_force_velocity(f), vv, atol=1e-9)


def test_tendon_closed_form():
    l_slack, f_max = 0.2, 1000.0
    assert mu.tendon_force(np.array(0.19), l_slack, f_max) == 0.0
    assert mu.tendon_force(np.array(l_slack * 1.04), l_slack, f_max) == pytest.approx(f_max)
    f = np.array([0.0, 10.0, 500.0, 1500.0])
    assert np.allclose(mu.tendon_force(mu.tendon_length(f, l_slack, f_max), l_slack, f_max), f)


def test_knee_moment_arm_never_changes_sign():
    """Beyond ±90° of its maximum a knee muscle's arm is 0 and its MTU length constant."""
    p = mu.leg_muscles(62.58)
    phi = np.linspace(0.2, np.pi, 400)
    assert np.all(mu.knee_moment_arm(phi) >= 0.0)
    l_mtu = mu.mtu_length(np.full_like(phi, np.pi), phi, p)
    for name in ("HAM", "RF", "VAS", "BFSH"):
        m = mu.MUSCLES.index(name)
        # an extensor shortens (a flexor lengthens) as the knee extends, at every angle
        assert np.all(np.diff(l_mtu[:, m]) * mu.KNEE_SIGN[m] <= 1e-12)
        _, tau_k = mu.joint_torques(np.eye(6)[m] * np.ones((len(phi), 1)), phi)
        assert np.all(tau_k * mu.KNEE_SIGN[m] >= 0.0)  # never a torque of the other sign


def test_activation_step_response():
    dt, a = 0.001, np.zeros(1)
    out = []
    for _ in range(50):
        a = mu.activation_step(a, np.ones(1), dt)
        out.append(a[0])
    t = dt * np.arange(1, 51)
    assert np.allclose(out, 1 - np.exp(-t / mu.TAU_ACT_S), atol=1e-12)


def _mtu_run(p, a, l_mtu, l0, dt, n, integrator):
    lce, forces = l0.copy(), []
    for _ in range(n):
        if integrator == "semi":
            lce, _, _ = mu.ce_step(a, lce, l_mtu, p, dt)
        else:
            v, _, _ = mu.ce_velocity(a, lce, l_mtu, p)
            lce = lce + dt * v
        forces.append(mu.tendon_force(l_mtu - lce, p.l_slack, p.f_max))
    return np.array(forces)


@pytest.mark.parametrize("a,step", [(0.05, 0.01), (0.5, 0.01), (1.0, -0.005), (0.01, 0.005)])
def test_tendon_step_response(a, step):
    """A step in MTU length: the 1 ms semi-implicit step follows a 10 µs explicit reference and settles
    at the isometric balance of the new length."""
    p = mu.leg_muscles(62.58)
    act = np.full(6, a)
    l_mtu0 = p.l_opt + p.l_slack
    l0 = mu.isometric_ce_length(act, l_mtu0, p)
    l_mtu = l_mtu0 + step
    ref = _mtu_run(p, act, l_mtu, l0, 1e-5, 30000, "explicit")[99::100]
    semi = _mtu_run(p, act, l_mtu, l0, 1e-3, 300, "semi")
    # after the first 5 ms (the step itself is an infinitely fast stretch of the tendon)
    err = np.abs(semi - ref) / p.f_max
    assert err[5:].max() < 0.12 and err[20:].max() < 0.06 and err[100:].max() < 0.015
    lce_eq = mu.isometric_ce_length(act, l_mtu, p)
    f_eq = mu.tendon_force(l_mtu - lce_eq, p.l_slack, p.f_max)
    assert np.allclose(semi[-1], f_eq, atol=0.01 * p.f_max)


def test_neural_delay_is_exact():
    d = C.DelayLine(5, np.zeros(3))
    xs = np.arange(1, 21)[:, None] * np.ones(3)
    out = np.array([d.push(x) for x in xs])
    assert np.all(out[:5] == 0)
    assert np.array_equal(out[5:], xs[:-5])
    assert C.DelayLine(0, np.zeros(1)).push(np.ones(1))[0] == 1.0
    ctrl = C.VNMController(R.get_robot("no_boom"), np.ones((2, 50)))
    assert ctrl.knee_delay.n == round(C.KNEE_DELAY_S / R.get_robot("no_boom").dt) == 5


def test_virtual_leg_torques_virtual_work():
    rng = np.random.default_rng(2)
    knee = rng.uniform(1.2, 1.9, 200)  # ATRIAS legs of 0.58-0.83 m, below the 0.84 m straight virtual leg
    phi_rel = rng.uniform(-0.5, 0.5, 200)
    length = 2 * 0.5 * np.cos(knee / 2)
    delta, phi_h, phi_k = G.virtual_leg(length, phi_rel)
    assert np.allclose(2 * G.VIRTUAL_SEGMENT_M * np.cos(delta), length)
    tau_h, tau_k = rng.normal(size=(2, 200)) * 30
    ta, tb = G.segment_torques(tau_h, tau_k, delta, knee)
    # τ_A δa_A + τ_B δa_B = τ_H δφ_H + τ_K δφ_K for a small motion of the segments
    eps = 1e-6
    da, db = rng.normal(size=(2, 200))
    a_a, a_b = phi_rel - knee / 2, phi_rel + knee / 2
    a2, b2 = a_a + eps * da, a_b + eps * db
    _, h2, k2 = G.virtual_leg(2 * 0.5 * np.cos((b2 - a2) / 2), (a2 + b2) / 2)
    lhs = ta * da + tb * db
    rhs = tau_h * (h2 - phi_h) / eps + tau_k * (k2 - phi_k) / eps
    assert np.allclose(lhs, rhs, rtol=1e-4, atol=1e-3)
    back_h, back_k = G.virtual_torques(ta, tb, delta, knee)
    assert np.allclose(back_h, tau_h) and np.allclose(back_k, tau_k)


def test_handover_cached_and_used():
    from dogbo.sim.controllers import reactive
    from dogbo.sim.controllers.vnmc import handover

    robot = R.get_robot("no_boom")
    ctrl = registry.make("50d", robot, np.ones((1, 50)))
    q, v = ctrl.start_state()
    q2, _ = registry.make("50d", robot, np.ones((1, 50))).start_state()
    assert np.array_equal(q, q2)
    # 10 counted steps, none before the reactive controller's first toggle, then the fixed delay
    t_min = reactive.NO_TOGGLE_S + handover.HANDOVER_AFTER_TOUCHDOWN_S
    assert t_min <= ctrl._handover.t_s < handover.MAX_HANDOVER_S
    assert ctrl._handover.stance.sum() == 1
    r = R.simulate(robot, "50d", np.ones((1, 50)), duration_s=0.01, keep_qpos_every=1, nthread=1)
    assert np.array_equal(r.qpos[0, 0], q)


def test_batch_equals_one_at_a_time():
    x = registry.space("50d").from_unit(np.random.default_rng(3).random((3, 50)))
    x[0] = NOMINAL
    batch = R.simulate("hardware", "50d", x, duration_s=1.0, nthread=1)
    for i in range(3):
        one = R.simulate("hardware", "50d", x[i : i + 1], duration_s=1.0, nthread=1)
        n = one.signals.n_valid[0]
        assert n == batch.signals.n_valid[i]
        assert np.array_equal(one.signals.com_x[0, :n], batch.signals.com_x[i, :n])
        assert one.outcome.status[0] == batch.outcome.status[i]


@pytest.mark.parametrize("level", ["no_boom", "hardware"])
def test_nominal_walks_short(level):
    r = R.simulate(level, "50d", NOMINAL[None], duration_s=3.0, nthread=1)
    assert r.outcome.status[0] == "walked", r.fall_reason
    assert r.outcome.mean_speed[0] > 0.3


def test_knee_stop_only_beyond_it():
    phi = np.radians([60.0, 74.0, 76.0, 120.0])
    tau = G.knee_stop_torque(phi, np.array([-5.0, 0.0, -5.0, -5.0]))
    assert tau[0] > 0 and tau[1] > 0 and tau[2] == 0 and tau[3] == 0


@pytest.mark.slow
@pytest.mark.parametrize("level", ["no_boom", "hardware", "simple_gears"])
def test_nominal_walks_30s(level):
    r = R.simulate(level, "50d", NOMINAL[None], duration_s=R.HARDWARE_EPISODE_S, nthread=1)
    assert r.outcome.status[0] == "walked", r.fall_reason


def test_map_of_the_50d_controller(tmp_path):
    from dogbo.maps import features as maps

    data = maps.build_map(maps.MapSpec("50d", "no_boom", 4, episode_s=0.3), tmp_path, nthread=1, progress=False)
    assert data.grid.shape == (4, 50)
    assert data.check_for("50d") is data
    assert np.all(data.x() >= 0.75) and np.all(data.x() <= 1.25)


def test_bo_run_with_the_50d_controller(tmp_path):
    from dogbo import experiment
    from dogbo.maps import features as maps

    fmap = maps.build_map(
        maps.MapSpec("50d", "hardware", 8, episode_s=0.3), tmp_path / "maps", nthread=1, progress=False
    )
    setting = experiment.Setting(controller="50d", method="adjusted_dog", runs=2, trials=3, hardware_episode_s=0.5)
    _, df = experiment.run(setting, fmap, tmp_path / "res", nthread=1)
    assert len(df) == 2 * 3 and {"x_0", "x_49", "phi_hw_0", "g_bar_0"} <= set(df.columns)
    assert df["x_0"].between(0.0, 1.0).all()


@pytest.mark.parametrize("level", ["hardware", "no_boom"])
def test_handover_is_the_batched_rollouts_state(level):
    """The handover's one-simulation loop repeats the rollout's actuation (motor envelope, gear
    breakaway): it must reach exactly the state the batched 5-D rollout reaches at that time."""
    from dogbo.sim.controllers import reactive
    from dogbo.sim.controllers.vnmc import handover

    robot = R.get_robot(level)
    h = handover.handover(robot)
    k = int(round(h.t_s / robot.dt))
    x = reactive.SPACES["5d"].nominal_free()[None]
    r = R.simulate(robot, "5d", x, duration_s=h.t_s + 0.01, keep_qpos_every=1, nthread=1)
    np.testing.assert_allclose(r.qpos[0, k], h.qpos, rtol=0, atol=1e-9)
