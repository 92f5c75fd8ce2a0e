"""The virtual leg of the VNMC on ATRIAS: a two-segment leg with hip and knee, mapped to and from
ATRIAS's pantograph (leg length and angle, the two spring torques).

The segment length ``VIRTUAL_SEGMENT_M = 0.42`` fits the leg the robot walks on: with its CoM
about 0.20 m above the hip, the reactive controller (CoM at 0.95 m) hands over with the hip at
0.76-0.78 m and the stance leg 0.73-0.76 m long. On the former 0.48 m segments (a virtual leg
straight at 0.96 m) that stance leg is a virtual knee of 98-105°, where VAS's moment arm
(0.023-0.030 m) carries at most 110-141 N m of the 176-188 N m body weight needs: the robot sank.
On 0.42 m segments (straight at 0.84 m) the same leg is a knee of 121-130° (VAS arm
0.045-0.049 m, up to about 200 N m), and a 0.80 m mid-stance leg 144°: a human-like stance
knee. The clearance length ``l_clr`` (params) scales with the segment; the muscles' lengths
depend on the joint angles only (moment arm times angle), so they keep their human values.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import legs

VIRTUAL_SEGMENT_M = 0.42
#: the segment length the tuning before this robot was found on (l_clr scales from it)
FORMER_SEGMENT_M = 0.48
MIN_DELTA_RAD = 1.0 * np.pi / 180.0
#: soft flexion stop of the virtual knee (a spring-damper beyond it, as Geyer & Herr's soft joint
#: limits): below 75° the knee extensors have no moment arm (muscle.knee_arm_angle), and ATRIAS's
#: light leg, driven by the swing hip's torque through the virtual leg (F_l has a τ_H term),
#: would otherwise fold into its mechanical knee stop. 75° is a 0.51 m leg, the reactive
#: controller's 0.5 m minimum.
KNEE_STOP_RAD = 75.0 * np.pi / 180.0
KNEE_STOP_NM_PER_RAD = 500.0
KNEE_STOP_NMS_PER_RAD = 10.0
MAX_AXIAL_N = 3000.0


def virtual_leg(length: np.ndarray, phi_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(δ, φ_H, φ_K) of the virtual leg from ATRIAS's leg length (m) and relative leg angle (rad)."""
    ratio = np.minimum(length / (2 * VIRTUAL_SEGMENT_M), np.cos(MIN_DELTA_RAD))
    delta = np.arccos(ratio)
    return delta, np.pi + phi_rel - delta, np.pi - 2.0 * delta


def knee_stop_torque(phi_k: np.ndarray, dphi_k: np.ndarray) -> np.ndarray:
    """Extending torque (N m) of the virtual knee's soft flexion stop at ``KNEE_STOP_RAD``."""
    beyond = np.maximum(KNEE_STOP_RAD - phi_k, 0.0)
    return np.where(beyond > 0.0, KNEE_STOP_NM_PER_RAD * beyond - KNEE_STOP_NMS_PER_RAD * np.minimum(dphi_k, 0.0), 0.0)


def segment_torques(
    tau_h: np.ndarray, tau_k: np.ndarray, delta: np.ndarray, knee: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """ATRIAS spring torques (τ_A, τ_B) that realise virtual hip/knee torques (N m)."""
    f_axial = np.clip((tau_h + 2.0 * tau_k) / (2 * VIRTUAL_SEGMENT_M * np.sin(delta)), -MAX_AXIAL_N, MAX_AXIAL_N)
    arm = legs.L_SEG * np.sin(0.5 * knee)
    return 0.5 * tau_h + f_axial * arm, 0.5 * tau_h - f_axial * arm


def virtual_torques(
    tau_a: np.ndarray, tau_b: np.ndarray, delta: np.ndarray, knee: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`segment_torques` (without the axial clip): (τ_H, τ_K) from (τ_A, τ_B)."""
    tau_h = tau_a + tau_b
    f_axial = (tau_a - tau_b) / (2.0 * legs.L_SEG * np.sin(0.5 * knee))
    return tau_h, 0.5 * (f_axial * 2 * VIRTUAL_SEGMENT_M * np.sin(delta) - tau_h)
