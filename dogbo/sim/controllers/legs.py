"""Planar kinematics of the pantograph leg and the series-elastic torque loop, batched.

Segment angles are absolute in the sagittal plane (torso pitch + joint angles), measured from
the downward vertical, positive swinging the foot backward (rotation about +y). The foot
(centre of the foot sphere) relative to the hip is ``L·u(a_A) + L·u(a_B)`` with
``u(a) = (-sin a, -cos a)``; motor A's spring drives ``a_A`` (thigh), motor B's drives ``a_B``
(shin), both reacting on the torso.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.robot import SEGMENT_LENGTH_M, SPRING_STIFFNESS_NM_PER_RAD, TORQUE_LIMIT_NM

L_SEG = SEGMENT_LENGTH_M
FOOT_RADIUS_M = 0.02
LEG_MIN_M, LEG_MAX_M = 0.5, 0.95  # SPEC §3.1 leg length limits
# spring-torque loop u = τ_d + K_P (τ_d - τ_s) - K_D τ̇_s  (≈ 200 rad/s closed-loop bandwidth)
TORQUE_LOOP_KP = 40.0
TORQUE_LOOP_KD = 0.37


def foot_position(a_a: np.ndarray, a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Foot-sphere centre relative to the hip (world axes), m; any matching shapes."""
    return (-L_SEG * (np.sin(a_a) + np.sin(a_b)), -L_SEG * (np.cos(a_a) + np.cos(a_b)))


def foot_velocity(a_a, a_b, ad_a, ad_b):
    """Foot velocity relative to the hip, m/s, from segment angles and rates."""
    return (-L_SEG * (np.cos(a_a) * ad_a + np.cos(a_b) * ad_b), L_SEG * (np.sin(a_a) * ad_a + np.sin(a_b) * ad_b))


def force_to_torque(a_a, a_b, fx, fz):
    """Spring torques (A, B) that make the foot push so the ground returns force (fx, fz), N."""
    # τ = -Jᵀ F with J the foot Jacobian w.r.t. the segment angles
    return (L_SEG * (np.cos(a_a) * fx - np.sin(a_a) * fz), L_SEG * (np.cos(a_b) * fx - np.sin(a_b) * fz))


def inverse_kinematics(px, pz):
    """Segment angles (a_A, a_B) that put the foot at (px, pz) from the hip; length clipped."""
    length = np.clip(np.hypot(px, pz), LEG_MIN_M, LEG_MAX_M)
    leg_angle = np.arctan2(-px, -pz)
    half = np.arccos(length / (2 * L_SEG))
    return leg_angle - half, leg_angle + half


def spring_torque_command(tau_d, spring_defl, spring_rate):
    """Motor command (output side, N m) from desired and measured spring torque."""
    tau_s = SPRING_STIFFNESS_NM_PER_RAD * spring_defl
    taud_s = SPRING_STIFFNESS_NM_PER_RAD * spring_rate
    u = tau_d + TORQUE_LOOP_KP * (tau_d - tau_s) - TORQUE_LOOP_KD * taud_s
    return np.clip(u, -TORQUE_LIMIT_NM, TORQUE_LIMIT_NM)
