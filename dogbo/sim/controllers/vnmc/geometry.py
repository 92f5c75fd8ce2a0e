"""The virtual leg of the VNMC on ATRIAS: a two-segment leg with hip and knee, mapped to and from
ATRIAS's pantograph (leg length and angle, the two spring torques)."""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import legs

VIRTUAL_SEGMENT_M = 0.48
MIN_DELTA_RAD = 1.0 * np.pi / 180.0
MAX_AXIAL_N = 3000.0


def virtual_leg(length: np.ndarray, phi_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(δ, φ_H, φ_K) of the virtual leg from ATRIAS's leg length (m) and relative leg angle (rad)."""
    ratio = np.minimum(length / (2 * VIRTUAL_SEGMENT_M), np.cos(MIN_DELTA_RAD))
    delta = np.arccos(ratio)
    return delta, np.pi + phi_rel - delta, np.pi - 2.0 * delta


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
