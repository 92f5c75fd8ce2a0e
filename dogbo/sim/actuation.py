"""What the motors can deliver: the DC motor's torque-speed envelope and the gear's breakaway
friction, applied per control tick to a batch (``nsim x nmotor`` arrays)."""

from __future__ import annotations

import math

import numba
import numpy as np

from dogbo.sim.robot import (
    CURRENT_LIMIT_A,
    GEAR_RATIO,
    MOTOR_KT,
    MOTOR_R_OHM,
    SUPPLY_V,
    TORQUE_LIMIT_NM,
    Robot,
    motor_torque_limit,
)

BREAKAWAY_SPEED_RADPS = 0.05  # rotor speed over which the friction falls from breakaway to Coulomb


def limit_motor_torque(robot: Robot, u_nm: np.ndarray, rotor_speed_radps: np.ndarray) -> np.ndarray:
    """Motor commands ``u_nm`` (N m, ``nsim x nmotor``) clipped to what the motors deliver at
    ``rotor_speed_radps``: the torque-speed envelope while motoring, the current limit while
    braking. Unchanged on a level without the envelope."""
    if not robot.motor_envelope:
        return u_nm
    w = rotor_speed_radps
    lim = np.where(u_nm * w > 0, motor_torque_limit(w), TORQUE_LIMIT_NM)
    return np.clip(u_nm, -lim, lim)


def breakaway_torque(robot: Robot, rotor_speed_radps: np.ndarray) -> np.ndarray:
    """Generalised force (N m) on the rotor hinges that, with ``frictionloss`` at the breakaway
    value, leaves Coulomb friction while sliding (zero on a level without gear friction)."""
    return robot.breakaway_nm * np.tanh(rotor_speed_radps / BREAKAWAY_SPEED_RADPS)


@numba.njit(cache=True)
def _apply(u, v, act_idx, rotor_idx, envelope, breakaway, qf):
    for i in range(u.shape[0]):
        for j in range(act_idx.shape[0]):
            a, r = act_idx[j], rotor_idx[j]
            w = v[i, r]
            if envelope:
                lim = TORQUE_LIMIT_NM
                if u[i, a] * w > 0:
                    current = min(max((SUPPLY_V - MOTOR_KT * abs(w) * GEAR_RATIO) / MOTOR_R_OHM, 0.0), CURRENT_LIMIT_A)
                    lim = min(current * MOTOR_KT * GEAR_RATIO, TORQUE_LIMIT_NM)
                u[i, a] = min(max(u[i, a], -lim), lim)
            if breakaway > 0:
                qf[i, r] = breakaway * math.tanh(w / BREAKAWAY_SPEED_RADPS)


def apply(
    robot: Robot, u: np.ndarray, qvel: np.ndarray, act_idx: np.ndarray, rotor_idx: np.ndarray, qfrc: np.ndarray
) -> None:
    """One tick's actuation of a batch, in place and compiled: ``u`` (``nsim x nu``, N m) clipped to
    the envelope (:func:`limit_motor_torque`), and the breakaway friction of
    :func:`breakaway_torque` written into ``qfrc`` (``nsim x nv``) at the rotor hinges.
    ``act_idx[j]`` is the actuator driving rotor ``rotor_idx[j]``; ``qvel`` is ``nsim x nv``."""
    _apply(u, qvel, act_idx, rotor_idx, robot.motor_envelope, float(robot.breakaway_nm), qfrc)
