"""The start state s0 every reactive episode begins from, the same on every level."""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import legs
from dogbo.sim.robot import BOOM_RADIUS_M, GRAVITY_MPS2, PIVOT_HEIGHT_M, SPRING_STIFFNESS_NM_PER_RAD, Robot

START_HIP_HEIGHT_M = 0.90
START_SPEED_MPS = 1.0
START_STANCE_FOOT_X_M = 0.05  # stance foot ahead of the hip
START_SWING_FOOT = (-0.20, 0.05)  # swing foot behind the hip, lifted (x, height), m


def initial_state(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """s0 as ``(qpos, qvel)``, the same for every episode on this level."""
    m = robot.model
    qpos, qvel = m.qpos0.copy(), np.zeros(m.nv)
    z = START_HIP_HEIGHT_M
    r0, r1, r2 = robot.root
    if robot.boom:
        beta = np.arcsin((PIVOT_HEIGHT_M - z) / BOOM_RADIUS_M)
        qpos[r1] = beta
        qvel[r0] = START_SPEED_MPS / (BOOM_RADIUS_M * np.cos(beta))
    else:
        qpos[r1] = z - PIVOT_HEIGHT_M
        qvel[r0] = START_SPEED_MPS
    stance_xz = (START_STANCE_FOOT_X_M, -(z - legs.FOOT_RADIUS_M))
    swing_xz = (START_SWING_FOOT[0], START_SWING_FOOT[1] + legs.FOOT_RADIUS_M - z)
    weight = robot.mass_kg * GRAVITY_MPS2
    for leg, (px, pz), loaded in ((1, stance_xz, True), (0, swing_xz, False)):
        a_a, a_b = legs.inverse_kinematics(np.array(px), np.array(pz))
        qpos[robot.thigh[leg]] = a_a
        qpos[robot.knee[leg]] = a_b - a_a
        ta, tb = legs.force_to_torque(a_a, a_b, 0.0, weight if loaded else 0.0)
        qpos[robot.rotor_a[leg]] = a_a + ta / SPRING_STIFFNESS_NM_PER_RAD
        qpos[robot.rotor_b[leg]] = a_b + tb / SPRING_STIFFNESS_NM_PER_RAD
        if loaded:  # foot at rest on the ground: J(q) q̇ = -v_hip
            j = legs.L_SEG * np.array([[-np.cos(a_a), -np.cos(a_b)], [np.sin(a_a), np.sin(a_b)]])
            ad = np.linalg.solve(j, [-START_SPEED_MPS, 0.0])
            for idx, rate in (
                (robot.thigh[leg], ad[0]),
                (robot.knee[leg], ad[1] - ad[0]),
                (robot.rotor_a[leg], ad[0]),
                (robot.rotor_b[leg], ad[1]),
            ):
                qvel[idx] = rate
    return qpos, qvel
