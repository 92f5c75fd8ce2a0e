"""What the motors can deliver: the DC motor's torque-speed envelope and the gear's breakaway
friction, applied per control tick to a batch (``nsim x nmotor`` arrays)."""

from __future__ import annotations

import numpy as np

from dogbo.sim.robot import TORQUE_LIMIT_NM, Robot, motor_torque_limit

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
