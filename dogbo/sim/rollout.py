"""Batched closed-loop episodes: many (controller parameters, robot) pairs on one thread pool.

Every episode starts from the same state s0 (the paper's assumption; :mod:`dogbo.sim.start`: at
rest, as the reference's model), unless the controller brings its own start state
(``start_state()``, e.g. a handover state). Each tick the controller computes all alive
simulations' commands at once (from ``control_q(qpos, qvel)`` if it has one, else from
``control(planar_state)``); ``mujoco.batch.Batch`` steps them on ``nthread`` threads. Logging and
the stop checks are one compiled loop over the batch. Fallen or diverged episodes leave the batch
and cost nothing more.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable

import mujoco
import numba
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
FOOT_RADIUS_M = legs.FOOT_RADIUS_M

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


FALL_REASONS = ("", "diverged", "pitch", "com_height", "speed", "airborne")  # codes 0..5
_JOINT_LIMIT_CODE = len(FALL_REASONS)  # + index of the joint


@numba.njit(cache=True)
def _observe(
    t, log_col, q, v, sens, warn, warn_codes, ids, boom, r0, r2, adr, lim_q, lim_lo, lim_hi, logs, foot_log, n_valid
):
    """Log and check every alive simulation at time ``t``; returns each one's stop code (0: goes on).

    ``ids`` are the alive simulations' rows in the logs; ``q``, ``v``, ``sens``, ``warn`` their rows
    of the batch. ``adr`` = sensor addresses (com, com_vel, foot_left, foot_right, grf_left,
    grf_right). ``log_col`` < 0: no log at this tick. Codes as :func:`_fall_reasons`; 1 also for a
    simulation MuJoCo warned about at its last step (it reset it), which is not logged.
    """
    n = q.shape[0]
    code = np.zeros(n, np.int64)
    for i in range(n):
        for w in warn_codes:
            if warn[i, w, 0] > 0:
                code[i] = 1
        if code[i]:
            continue
        c0, c1, c2 = sens[i, adr[0]], sens[i, adr[0] + 1], sens[i, adr[0] + 2]
        if boom:
            yaw = q[i, r0]
            ang = math.atan2(c0, BOOM_RADIUS_M - c1)
            ang = yaw + (ang - yaw + math.pi) % (2.0 * math.pi) - math.pi
            com_x = BOOM_RADIUS_M * ang
            com_vx = sens[i, adr[1]] * math.cos(ang) + sens[i, adr[1] + 1] * math.sin(ang)
        else:
            com_x, com_vx = c0, sens[i, adr[1]]
        fl = sens[i, adr[2] + 2] - FOOT_RADIUS_M
        fr = sens[i, adr[3] + 2] - FOOT_RADIUS_M
        grf = sens[i, adr[4]] + sens[i, adr[5]]
        pitch = q[i, r2]
        if log_col >= 0:
            j = ids[i]
            logs[0, j, log_col] = com_x
            logs[1, j, log_col] = c2
            logs[2, j, log_col] = com_vx
            logs[3, j, log_col] = pitch
            foot_log[j, log_col, 0] = fl
            foot_log[j, log_col, 1] = fr
            n_valid[j] = log_col + 1
        if t <= 0.0:
            continue
        bad = False
        for k in range(q.shape[1]):
            if not math.isfinite(q[i, k]):
                bad = True
        for k in range(v.shape[1]):
            if not abs(v[i, k]) < DIVERGED_SPEED:
                bad = True
        if bad:
            code[i] = 1
        elif abs(pitch) > FALL_PITCH_RAD:
            code[i] = 2
        elif c2 < FALL_COM_HEIGHT_M and t > FALL_COM_HEIGHT_AFTER_S:
            code[i] = 3
        elif abs(com_vx) > FALL_SPEED_MPS:
            code[i] = 4
        elif grf < FLIGHT_FORCE_N and t > FLIGHT_STOP_AFTER_S:
            code[i] = 5
        else:
            for j in range(lim_q.shape[0]):
                qj = q[i, lim_q[j]]
                if qj < lim_lo[j] + JOINT_LIMIT_MARGIN_RAD or qj > lim_hi[j] - JOINT_LIMIT_MARGIN_RAD:
                    code[i] = _JOINT_LIMIT_CODE + j
                    break
    return code


def _reason_names(codes: np.ndarray, limits: _JointLimits) -> np.ndarray:
    names = list(FALL_REASONS) + [f"joint_limit:{n}" for n in limits.names]
    return np.array(names)[codes]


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

    logs = np.full((4, nsim, nrec), np.nan, np.float32)  # com_x, com_z, com_vx, pitch
    foot_z = np.full((nsim, nrec, 2), np.nan, np.float32)
    n_valid = np.zeros(nsim, np.int64)
    fell = np.zeros(nsim, bool)
    diverged = np.zeros(nsim, bool)
    reason = np.zeros(nsim, np.int64)  # FALL_REASONS codes
    rotor_idx = np.concatenate([robot.rotor_a, robot.rotor_b])
    act_idx = np.concatenate([robot.act_a, robot.act_b])
    limits = _JointLimits.of(m)
    sd = _sensor_slices(m)
    adr = np.array([sd[k].start for k in ("com", "com_vel", "foot_left", "foot_right", "grf_left", "grf_right")])
    root_yaw_or_x, root_pitch = int(robot.root[0]), int(robot.root[2])
    warn = batch.warning
    qf_all = np.zeros((nsim, m.nv))  # breakaway friction on the rotor hinges, rows of the alive ones
    control_q = getattr(ctrl_obj, "control_q", None)  # a controller may read qpos/qvel directly

    qpos_log = None
    if keep_qpos_every > 0:
        qpos_log = np.full((nsim, nstep // keep_qpos_every + 1, m.nq), np.nan)
    ctrl_log = np.full((nsim, nstep, m.nu), np.nan) if keep_ctrl else None
    alive = np.arange(nsim)
    sel: np.ndarray | slice = slice(None)  # rows of the alive simulations: views while all are
    steps_taken = 0

    def drop(stop: np.ndarray, codes: np.ndarray) -> None:
        """Stop the alive simulations where ``stop`` is true, recording why (their codes)."""
        nonlocal alive, sel
        ids = alive[stop]
        diverged[ids] = codes[stop] == 1
        fell[ids] = codes[stop] != 1
        reason[ids] = codes[stop]
        keep = ~stop
        alive = alive[keep]
        sel = alive  # fancy indexing from now on
        ctrl_obj.select(keep)

    for k in range(nstep + 1):
        t = k * dt
        q, v = qpos[sel], qvel[sel]
        # --- logging and stop checks, on the state reached by the last step
        if qpos_log is not None and k % keep_qpos_every == 0:
            qpos_log[sel, k // keep_qpos_every] = q
        log_col = k // record_every if k % record_every == 0 else -1
        codes = _observe(
            t,
            log_col,
            q,
            v,
            sensordata[sel],
            warn[sel],
            _DIVERGENCE_WARNINGS,
            alive,
            robot.boom,
            root_yaw_or_x,
            root_pitch,
            adr,
            limits.qpos,
            limits.lo,
            limits.hi,
            logs,
            foot_z,
            n_valid,
        )
        if codes.any():
            stop = codes != 0
            drop(stop, codes)
            q, v = q[~stop], v[~stop]
        if k == nstep or alive.size == 0:
            break
        # --- control and actuation
        u = control_q(q, v) if control_q is not None else ctrl_obj.control(robot.planar(q, v))
        qf = qf_all[: alive.size]
        actuation.apply(robot, u, v, act_idx, rotor_idx, qf)
        ctrl[sel] = u
        if ctrl_log is not None:
            ctrl_log[sel, k] = u
        if robot.breakaway_nm > 0:
            qfrc[sel] = qf
        try:
            batch.step(ids=None if isinstance(sel, slice) else alive)
        except SimulationError as err:
            failed = np.isin(alive, err.ids)
            drop(failed, np.where(failed, 1, 0))
        steps_taken += alive.size
        if progress is not None and k % 100 == 0:
            progress(k)
    wall = time.perf_counter() - t0
    signals = gait.GaitSignals(
        dt=dt * record_every,
        duration_s=duration_s,
        com_x=logs[0],
        com_z=logs[1],
        com_vx=logs[2],
        pitch=logs[3],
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
