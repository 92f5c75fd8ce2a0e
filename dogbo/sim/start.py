"""The start state s0 every reactive episode begins from, the same on every level.

As in the reference's model (docs/reference_robot.md, section 1): the robot at rest, torso
upright, both legs vertical, the CoM at the reference's 0.94 m (hip 0.76 m), the right leg 0.70 m
long with its foot in the air, springs unloaded (motor angles equal to the link angles). The
reference's left leg is 0.86 m long, which at that height would start 10 cm inside the ground;
here it is 0.74 m long, so its foot just touches the ground.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import legs
from dogbo.sim.robot import BOOM_RADIUS_M, PIVOT_HEIGHT_M, Robot

START_LEG_LENGTH_M = (0.74, 0.70)  # left, right: hip to foot centre
START_HIP_HEIGHT_M = START_LEG_LENGTH_M[0] + legs.FOOT_RADIUS_M  # the left foot touches the ground
START_SPEED_MPS = 0.0


def initial_state(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """s0 as ``(qpos, qvel)``, the same for every episode on this level."""
    m = robot.model
    qpos, qvel = m.qpos0.copy(), np.zeros(m.nv)
    z = START_HIP_HEIGHT_M
    r0, r1, r2 = robot.root
    if robot.boom:
        qpos[r1] = np.arcsin((PIVOT_HEIGHT_M - z) / BOOM_RADIUS_M)
    else:
        qpos[r1] = z - PIVOT_HEIGHT_M
    qpos[r2] = 0.0
    for leg, length in enumerate(START_LEG_LENGTH_M):
        a_a, a_b = legs.inverse_kinematics(np.array(0.0), np.array(-length))
        qpos[robot.thigh[leg]] = a_a
        qpos[robot.knee[leg]] = a_b - a_a
        qpos[robot.rotor_a[leg]] = a_a
        qpos[robot.rotor_b[leg]] = a_b
    return qpos, qvel
