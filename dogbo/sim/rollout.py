"""Batched closed-loop episodes: many (controller parameters, robot) pairs on one thread pool.

Every episode starts from the same state s0 (the paper's assumption), unless the controller brings
its own start state (``start_state()``, e.g. a handover state): mid-stance on the right leg,
hip at 0.90 m, moving forward at 1 m/s, springs preloaded with the stance torques. Each tick the
numpy controller computes all alive simulations' commands at once; ``mujoco.batch.Batch`` steps
them on ``nthread`` threads. Fallen or diverged episodes leave the batch and cost nothing more.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable

import mujoco
import numpy as np
from mujoco.batch import Batch, SimulationError

from dogbo.sim import actuation, gait, perturb
from dogbo.sim.controllers import legs, registry
from dogbo.sim.robot import (
    BOOM_RADIUS_M,
    Robot,
    build_robot,
    check_level,
)
from dogbo.sim.start import initial_state

# Fall detection (SPEC §4)
FALL_PITCH_RAD = np.deg2rad(60.0)
FALL_COM_HEIGHT_M = 0.7
FALL_COM_HEIGHT_AFTER_S = 0.5
FALL_SPEED_MPS = 2.0
FLIGHT_STOP_AFTER_S = 1.0  # from then on, any tick with neither foot on the ground ends the episode
FLIGHT_FORCE_N = 0.5  # total normal ground force below which the robot is in flight
JOINT_LIMIT_MARGIN_RAD = 0.01
DIVERGED_SPEED = 1e3  # rad/s or m/s in any joint: a numerical blow-up, not a fall
CONTACT_HEIGHT_M = 0.0  # foot bottom at or below the ground surface: in contact

# warnings after which a simulation's state is not to be trusted (MuJoCo resets it)
_DIVERGENCE_WARNINGS = np.array(
    [
        int(getattr(mujoco.mjtWarning, w))
        for w in (
            "mjWARN_CONTACTFULL",
            "mjWARN_CNSTRFULL",
            "mjWARN_BADQPOS",
            "mjWARN_BADQVEL",
            "mjWARN_BADQACC",
            "mjWARN_BADCTRL",
        )
    ]
)

MAP_EPISODE_S = 5.0
HARDWARE_EPISODE_S = 30.0

_ROBOTS: dict[str, Robot] = {}


def get_robot(level: str) -> Robot:
    """The compiled robot of a fidelity level (compiled once per process)."""
    check_level(level)
    if level not in _ROBOTS:
        _ROBOTS[level] = build_robot(level)
    return _ROBOTS[level]


@dataclasses.dataclass
class Rollout:
    """Result of :func:`simulate` for ``nsim`` episodes."""

    level: str
    params: np.ndarray  # nsim x len(space.names): all the controller's parameters (its own units)
    factors: np.ndarray  # nsim x nfactor perturbation scale factors
    signals: gait.GaitSignals
    outcome: gait.GaitOutcome
    fall_reason: np.ndarray  # (nsim,) str: '' if none
    sim_steps: int  # MuJoCo steps actually taken (summed over simulations)
    wall_s: float
    qpos: np.ndarray | None = None  # nsim x nframe x nq if asked for (keep_qpos_every)
    qpos_dt: float = 0.0
    ctrl: np.ndarray | None = None  # nsim x nstep x nu if asked for (keep_ctrl)


def _sensor_slices(m: mujoco.MjModel) -> dict[str, slice]:
    out = {}
    for i in range(m.nsensor):
        adr, dim = m.sensor_adr[i], m.sensor_dim[i]
        out[m.sensor(i).name] = slice(adr, adr + dim)
    return out


@dataclasses.dataclass(frozen=True)
class _JointLimits:
    """Mechanical stops of the leg joints: names, qpos indices, ranges."""

    names: list[str]
    qpos: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def of(cls, m: mujoco.MjModel) -> _JointLimits:
        ids = [j for j in range(m.njnt) if m.jnt_limited[j] and m.joint(j).name.startswith(("thigh", "knee"))]
        return cls([m.joint(j).name for j in ids], m.jnt_qposadr[ids], m.jnt_range[ids, 0], m.jnt_range[ids, 1])


def _gait_sample(robot: Robot, q: np.ndarray, sensordata: np.ndarray, sd: dict[str, slice]):
    """CoM forward position, height, forward velocity and foot heights from the sensors."""
    com, comv = sensordata[:, sd["com"]], sensordata[:, sd["com_vel"]]
    if robot.boom:
        # the CoM's angle about the pivot, unwrapped around the boom's yaw, as arc length
        yaw = q[:, robot.root[0]]
        ang = np.arctan2(com[:, 0], BOOM_RADIUS_M - com[:, 1])
        ang = yaw + (ang - yaw + np.pi) % (2 * np.pi) - np.pi
        com_x = BOOM_RADIUS_M * ang
        com_vx = comv[:, 0] * np.cos(ang) + comv[:, 1] * np.sin(ang)
    else:
        com_x, com_vx = com[:, 0], comv[:, 0]
    # foot bottom height: foot-sphere centre minus its radius
    fz = np.stack([sensordata[:, sd["foot_left"]][:, 2], sensordata[:, sd["foot_right"]][:, 2]], 1)
    grf = sensordata[:, sd["grf_left"]][:, 0] + sensordata[:, sd["grf_right"]][:, 0]
    return com_x, com[:, 2], com_vx, fz - legs.FOOT_RADIUS_M, grf


FALL_REASONS = ("", "diverged", "pitch", "com_height", "speed", "airborne")  # codes 0..5
_JOINT_LIMIT_CODE = len(FALL_REASONS)  # + index of the joint


def _fall_reasons(t: float, st, q, com_z, com_vx, airborne: np.ndarray, limits: _JointLimits) -> np.ndarray:
    """Why each simulation fell at time ``t`` (SPEC §4) as a code, 0 if it did not; (nsim,) int.

    Codes index :data:`FALL_REASONS`; ``_JOINT_LIMIT_CODE + j`` is joint ``limits.names[j]``.
    """
    code = np.zeros(q.shape[0], np.int64)
    checks = (
        (np.abs(st.pitch) > FALL_PITCH_RAD, 2),
        ((com_z < FALL_COM_HEIGHT_M) & (t > FALL_COM_HEIGHT_AFTER_S), 3),
        (np.abs(com_vx) > FALL_SPEED_MPS, 4),
        (airborne & (t > FLIGHT_STOP_AFTER_S), 5),
    )
    for mask, c in checks:
        code[(code == 0) & mask] = c
    qj = q[:, limits.qpos]
    at_limit = (qj < limits.lo + JOINT_LIMIT_MARGIN_RAD) | (qj > limits.hi - JOINT_LIMIT_MARGIN_RAD)
    hit = at_limit.any(1) & (code == 0)
    code[hit] = _JOINT_LIMIT_CODE + at_limit[hit].argmax(1)
    return code


def _reason_names(codes: np.ndarray, limits: _JointLimits) -> np.ndarray:
    names = list(FALL_REASONS) + [f"joint_limit:{n}" for n in limits.names]
    return np.array(names)[codes]


def _select_state(st, keep: np.ndarray):
    return type(st)(**{f.name: getattr(st, f.name)[keep] for f in dataclasses.fields(st)})


def simulate(
    level: str | Robot,
    controller: str,
    params: np.ndarray,
    duration_s: float = MAP_EPISODE_S,
    perturbation: float = 0.0,
    seeds: Iterable[int] | None = None,
    nthread: int = 2,
    record_every: int = 1,
    progress: Callable[[int], None] | None = None,
    keep_qpos_every: int = 0,
    keep_ctrl: bool = False,
) -> Rollout:
    """Simulate ``nsim`` episodes of a controller, one per row of ``params``.

    Args:
      level: fidelity level name (``hardware``, ``simple_gears``, ``no_boom``) or a Robot.
      controller: controller name (``registry.CONTROLLERS``: ``5d``, ``9d``, ...).
      params: ``nsim x d`` free parameters in the controller's units (validated against its box).
      duration_s: nominal episode length T, s (maps 5 s, hardware trials 30 s).
      perturbation: p of the per-robot scale factors in [1-p, 1+p].
      seeds: one seed per simulation for the perturbation draw (default 0..nsim-1).
      nthread: MuJoCo batch threads.
      record_every: log gait signals every this many ticks (1 = every 1 ms tick).
      progress: called with the number of ticks done, every 100 ticks.
      keep_qpos_every: if > 0, keep ``qpos`` every this many ticks (``Rollout.qpos``,
        ``nsim x nframe x nq``, NaN after an episode ended), e.g. to render it.
      keep_ctrl: keep every tick's motor commands (``Rollout.ctrl``, ``nsim x nstep x nu``).
    """
    robot = get_robot(level) if isinstance(level, str) else level
    ctrl_obj = registry.make(controller, robot, params)
    full = ctrl_obj.params
    nsim = full.shape[0]
    duration_s = float(duration_s)
    if not np.isfinite(duration_s) or duration_s <= 0:
        raise ValueError(f"duration_s must be positive; got {duration_s}")
    if record_every < 1:
        raise ValueError("record_every must be >= 1")
    seeds = np.arange(nsim) if seeds is None else np.asarray(list(seeds), dtype=np.int64)
    if seeds.shape != (nsim,):
        raise ValueError(f"need one seed per simulation ({nsim}); got {seeds.shape}")
    factors = perturb.draw_factors(perturbation, seeds)

    t0 = time.perf_counter()
    m = robot.model
    dt = robot.dt
    nstep = int(round(duration_s / dt))
    nrec = nstep // record_every + 1
    batch = Batch(m, nsim, nthread=nthread)
    perturb.apply_factors(batch, robot, factors)
    start = getattr(ctrl_obj, "start_state", None)  # a controller may bring its own start state
    q0, v0 = start() if start is not None else initial_state(robot)
    qpos, qvel, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    qfrc = batch.bind("qfrc_applied")
    qpos[:] = q0
    qvel[:] = v0
    batch.forward()
    sensordata = batch.bind("sensordata")
    batch.forward()

    sig = {k: np.full((nsim, nrec), np.nan, np.float32) for k in ("com_x", "com_z", "com_vx", "pitch")}
    foot_z = np.full((nsim, nrec, 2), np.nan, np.float32)
    n_valid = np.zeros(nsim, np.int64)
    fell = np.zeros(nsim, bool)
    diverged = np.zeros(nsim, bool)
    reason = np.zeros(nsim, np.int64)  # FALL_REASONS codes
    rotor_idx = np.concatenate([robot.rotor_a, robot.rotor_b])
    act_idx = np.concatenate([robot.act_a, robot.act_b])
    limits = _JointLimits.of(m)

    qpos_log = None
    if keep_qpos_every > 0:
        qpos_log = np.full((nsim, nstep // keep_qpos_every + 1, m.nq), np.nan)
    ctrl_log = np.full((nsim, nstep, m.nu), np.nan) if keep_ctrl else None
    alive = np.arange(nsim)
    sel: np.ndarray | slice = slice(None)  # rows of the alive simulations: views while all are
    steps_taken = 0
    sd = _sensor_slices(m)

    def drop(mask: np.ndarray, why: np.ndarray | int, diverging: bool) -> None:
        """Stop the alive simulations where ``mask`` is true, recording why (a reason code)."""
        nonlocal alive, sel, st
        ids = alive[mask]
        (diverged if diverging else fell)[ids] = True
        reason[ids] = why if np.isscalar(why) else why[mask]
        keep = ~mask
        alive = alive[keep]
        sel = alive  # fancy indexing from now on
        ctrl_obj.select(keep)
        st = _select_state(st, keep)

    for k in range(nstep + 1):
        t = k * dt
        q, v = qpos[sel], qvel[sel]
        st = robot.planar(q, v)
        # --- logging and fall checks, on the state reached by the last step
        com_x, com_z, com_vx, fz, grf = _gait_sample(robot, q, sensordata[sel], sd)
        if qpos_log is not None and k % keep_qpos_every == 0:
            qpos_log[sel, k // keep_qpos_every] = q
        if k % record_every == 0:
            r = k // record_every
            for name, value in (("com_x", com_x), ("com_z", com_z), ("com_vx", com_vx), ("pitch", st.pitch)):
                sig[name][sel, r] = value
            foot_z[sel, r] = fz
            n_valid[sel] = r + 1
        # non-finite or physically impossible speeds: the integrator blew up
        bad = ~np.isfinite(q).all(1) | ~(np.abs(v) < DIVERGED_SPEED).all(1)
        if t > 0:
            if bad.any():
                drop(bad, 1, diverging=True)
                q, com_z, com_vx, grf = q[~bad], com_z[~bad], com_vx[~bad], grf[~bad]
            why = _fall_reasons(t, st, q, com_z, com_vx, grf < FLIGHT_FORCE_N, limits)
            fallen = why != 0
            if fallen.any():
                drop(fallen, why, diverging=False)
        if k == nstep or alive.size == 0:
            break
        # --- control and actuation
        u = ctrl_obj.control(st)
        w = v[:, rotor_idx] if isinstance(sel, slice) else qvel[sel][:, rotor_idx]  # rotor speeds, rad/s
        u[:, act_idx] = actuation.limit_motor_torque(robot, u[:, act_idx], w)
        ctrl[sel] = u
        if ctrl_log is not None:
            ctrl_log[sel, k] = u
        if robot.breakaway_nm > 0:
            # frictionloss holds the breakaway value; sliding gets back the part above Coulomb
            qf = np.zeros((alive.size, m.nv))
            qf[:, rotor_idx] = actuation.breakaway_torque(robot, w)
            qfrc[sel] = qf
        try:
            batch.step(ids=None if isinstance(sel, slice) else alive)
        except SimulationError as err:
            drop(np.isin(alive, err.ids), 1, diverging=True)
        steps_taken += alive.size
        # MuJoCo resets a simulation after a bad qpos/qvel/qacc: its warning counters tell
        warned = (batch.warning[sel][:, _DIVERGENCE_WARNINGS, 0] > 0).any(1)
        if warned.any():
            drop(warned, 1, diverging=True)
        if progress is not None and k % 100 == 0:
            progress(k)
    wall = time.perf_counter() - t0
    signals = gait.GaitSignals(
        dt=dt * record_every,
        duration_s=duration_s,
        com_x=sig["com_x"],
        com_z=sig["com_z"],
        com_vx=sig["com_vx"],
        pitch=sig["pitch"],
        foot_z=foot_z,
        contact=foot_z <= CONTACT_HEIGHT_M,
        n_valid=n_valid,
        fell=fell,
        diverged=diverged,
    )
    outcome = gait.evaluate(signals)
    return Rollout(
        level=robot.level,
        params=full,
        factors=factors,
        signals=signals,
        outcome=outcome,
        fall_reason=_reason_names(reason, limits),
        sim_steps=steps_taken,
        wall_s=wall,
        qpos=qpos_log,
        qpos_dt=dt * keep_qpos_every,
        ctrl=ctrl_log,
    )
