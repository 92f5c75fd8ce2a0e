"""The VNMC's start: the state the reactive controller reaches after 10 steps, cached per level.

As in the reference, every 50-D episode starts where the nominal 5-D reactive controller is after
10 steps from s0: the robot is simulated once per fidelity level (one episode, MuJoCo directly)
until ``HANDOVER_AFTER_TOUCHDOWN_S`` after its 10th counted touchdown (the controller's step
count, as the reference's StepCount), early in single stance. The
muscles start in a state matched to that moment: the stance leg's spring torques are turned into
virtual hip and knee torques and carried by GLU or HFL (hip) and VAS or BFSH (knee) with their
tendons stretched to those forces (a knee muscle whose moment arm is zero at that knee angle,
see ``muscle.knee_arm_angle``, carries none); every other muscle is isometric at a small
activation. On the current robot the handover comes at t ≈ 2.4-2.6 s in a crouched gait (hip at
0.76-0.78 m, stance leg 0.73-0.76 m, swing leg 0.57-0.59 m, virtual swing knee ≈ 85-89° on the 0.42 m segments).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from dogbo.sim import actuation
from dogbo.sim.controllers import legs, reactive
from dogbo.sim.controllers.vnmc import muscle as mu
from dogbo.sim.controllers.vnmc.geometry import virtual_leg, virtual_torques
from dogbo.sim.robot import SPRING_STIFFNESS_NM_PER_RAD, Robot
from dogbo.sim.start import initial_state

HANDOVER_STEPS = 10
HANDOVER_AFTER_TOUCHDOWN_S = 0.15
REST_ACTIVATION = 0.05
MAX_HANDOVER_S = 10.0

_CACHE: dict[tuple[str, int], Handover] = {}


@dataclasses.dataclass(frozen=True)
class Handover:
    """Start state of a VNMC episode on one level. Leg arrays ``(2,)``, muscle arrays ``(2, 6)``."""

    level: str
    t_s: float  # time of the handover in the reactive episode
    qpos: np.ndarray
    qvel: np.ndarray
    stance: np.ndarray  # bool (2,): the stance leg at handover
    t_swing: np.ndarray  # time since the swing leg's lift-off, s
    com_speed: float  # CoM forward speed, m/s
    act: np.ndarray
    l_ce: np.ndarray
    force: np.ndarray


def _reactive_until_handover(robot: Robot) -> tuple[float, np.ndarray, np.ndarray, int]:
    m = robot.model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = initial_state(robot)
    mujoco.mj_forward(m, d)
    ctrl = reactive.ReactiveController(robot, reactive.SPACES["5d"].full(reactive.SPACES["5d"].nominal_free()))
    rotor = np.concatenate([robot.rotor_a, robot.rotor_b])
    act = np.concatenate([robot.act_a, robot.act_b])
    for k in range(int(MAX_HANDOVER_S / robot.dt)):
        t = k * robot.dt
        st = robot.planar(d.qpos[None].copy(), d.qvel[None].copy())
        count, t_td = int(ctrl.step_count[0]), float(ctrl.t_last_step[0])
        if count >= HANDOVER_STEPS and t - t_td >= HANDOVER_AFTER_TOUCHDOWN_S - 1e-9:
            return t, d.qpos.copy(), d.qvel.copy(), int(ctrl.stance[0])
        u = ctrl.control(st)[0].copy()
        w = d.qvel[rotor]
        u[act] = actuation.limit_motor_torque(robot, u[act], w)
        d.ctrl[:] = u
        if robot.breakaway_nm > 0:
            d.qfrc_applied[:] = 0.0
            d.qfrc_applied[rotor] = actuation.breakaway_torque(robot, w)
        mujoco.mj_step(m, d)
    raise RuntimeError(f"the reactive controller did not take {HANDOVER_STEPS} steps on {robot.level}")


def muscle_state(
    robot: Robot, qpos: np.ndarray, qvel: np.ndarray, stance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(activation, CE length, force), each ``(2, 6)``, matched to the springs' torques at ``qpos``."""
    p = mu.leg_muscles(robot.mass_kg)
    s = robot.planar(qpos[None], qvel[None])
    thigh, knee = s.thigh[0], s.knee[0]
    half = 0.5 * knee
    delta, phi_h, phi_k = virtual_leg(2 * legs.L_SEG * np.cos(half), thigh + half)
    l_mtu = mu.mtu_length(phi_h, phi_k, p)  # (2, 6)
    tau_a = SPRING_STIFFNESS_NM_PER_RAD * (s.rotor_a[0] - thigh)
    tau_b = SPRING_STIFFNESS_NM_PER_RAD * (s.rotor_b[0] - thigh - knee)
    tau_h, tau_k = virtual_torques(tau_a, tau_b, delta, knee)
    act = np.full((2, 6), REST_ACTIVATION)
    l_ce = mu.isometric_ce_length(act, l_mtu, p)
    force = mu.tendon_force(l_mtu - l_ce, p.l_slack, p.f_max)
    r_k = mu.knee_moment_arm(phi_k)
    for leg in np.flatnonzero(stance):
        hip_m = 1 if tau_h[leg] > 0 else 0  # GLU extends, HFL flexes
        knee_m = 4 if tau_k[leg] > 0 else 5  # VAS extends, BFSH flexes
        pairs = [(hip_m, abs(tau_h[leg]) / mu.HIP_ARM[hip_m])]
        if r_k[leg, knee_m] > 0.0:  # a knee muscle beyond its moment-arm range carries nothing
            pairs.append((knee_m, abs(tau_k[leg]) / r_k[leg, knee_m]))
        for m_i, need in pairs:
            f = min(need, 0.9 * p.f_max[m_i])
            l_se = mu.tendon_length(f, p.l_slack[m_i], p.f_max[m_i])
            lc = max(l_mtu[leg, m_i] - l_se, 0.3 * p.l_opt[m_i])
            fl = mu.force_length(lc, p.l_opt[m_i])
            pe, be = mu.passive_forces(
                np.array([lc]),
                mu.MuscleParams(*(np.array([getattr(p, k)[m_i]]) for k in ("f_max", "l_opt", "l_slack", "v_max"))),
            )
            act[leg, m_i] = np.clip((f - pe[0] + be[0]) / (p.f_max[m_i] * fl), 0.01, 1.0)
            l_ce[leg, m_i] = lc
            force[leg, m_i] = mu.tendon_force(l_mtu[leg, m_i] - lc, p.l_slack[m_i], p.f_max[m_i])
    return act, l_ce, force


def handover(robot: Robot) -> Handover:
    """The cached handover of ``robot``'s level (computed on first use)."""
    key = (robot.level, id(robot.model))
    if key not in _CACHE:
        t, qpos, qvel, st_leg = _reactive_until_handover(robot)
        stance = np.array([st_leg == 0, st_leg == 1])
        act, l_ce, force = muscle_state(robot, qpos, qvel, stance)
        s = robot.planar(qpos[None], qvel[None])
        com_speed = float(s.xd[0] + robot.com_offset_m * np.cos(s.pitch[0]) * s.pitchd[0])
        _CACHE[key] = Handover(
            level=robot.level,
            t_s=t,
            qpos=qpos,
            qvel=qvel,
            stance=stance,
            t_swing=np.where(stance, 0.0, HANDOVER_AFTER_TOUCHDOWN_S),
            com_speed=com_speed,
            act=act,
            l_ce=l_ce,
            force=force,
        )
    return _CACHE[key]
