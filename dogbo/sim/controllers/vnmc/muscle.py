"""Hill-type muscle-tendon units (Geyer & Herr 2010), pure numpy, batched over any leading shape.

Each unit is a contractile element (CE) with a parallel elastic element (PE) and a buffer
elasticity (BE), in series with an elastic tendon (SE). Lengths are in metres, forces in newtons,
velocities in m/s; the last axis of every state array runs over the muscles of :data:`MUSCLES`.

* Excitation-contraction: ``da/dt = (S - a) / tau``, ``tau = 0.01 s``, integrated exactly over a tick.
* Force-length: ``f_l = exp(c |(l_ce/l_opt - 1) / w|^3)``, ``w = 0.56``, ``c = ln 0.05``
  (``f_l = 0.05`` at ``l_ce = l_opt (1 ± w)``).
* Force-velocity, ``v`` the CE lengthening speed in ``l_opt/s`` (``v < 0`` shortening):
  ``f_v = (v_max + v) / (v_max - K v)`` for ``v <= 0`` and
  ``f_v = N + (N - 1) (v - v_max) / (7.56 K v + v_max)`` for ``v > 0``;
  ``N = 1.5``, ``K = 5``, ``v_max = 12 l_opt/s``. (Geyer & Herr write the lengthening branch with
  the opposite sign of ``v``; this is the same curve: ``f_v(0) = 1``, ``f_v -> N + (N-1)/(7.56 K)``.)
* Tendon: ``f_se = ((l_se - l_slack) / (l_slack eps_ref))^2`` for ``l_se > l_slack``, ``eps_ref = 0.04``.
* PE: ``F_max ((l_ce - l_opt) / (l_opt w))^2`` above ``l_opt``; BE:
  ``F_max ((l_ce - l_opt (1 - w)) / (l_opt w / 2))^2`` below ``l_opt (1 - w)``.

* Knee moment arm ``r0 cos(φ - φ_max)`` within ±90° of ``φ_max`` and 0 beyond
  (:func:`knee_arm_angle`; the MTU length integrates the same arm, so it stays constant there).
  Unclipped, the cosine changes sign: at a virtual knee below 75° (an ATRIAS leg shorter than
  0.59 m, e.g. the swing leg at the handover) VAS and RF would flex the knee and, below 90°, BFSH
  and HAM extend it, and the swing knee's reflexes would drive it into its mechanical stop.

The CE length is the state: the force balance ``F_se = F_ce + F_pe - F_be`` gives ``f_v`` and,
inverted, the CE velocity. The CE length is advanced by a semi-implicit Euler step: the explicit
velocity divided by ``1 + dt·λ``, ``λ`` the secant stiffness of the CE-tendon ODE towards force
balance. For slow dynamics this is the explicit step; it cannot step past force balance, so it
stays stable at a 1 ms tick for stiff tendons at low activation, where explicit Euler diverges.
"""

from __future__ import annotations

import dataclasses

import numpy as np

TAU_ACT_S = 0.01
FL_W = 0.56
FL_C = float(np.log(0.05))
FV_N = 1.5
FV_K = 5.0
VMAX_LOPT = 12.0
EPS_REF = 0.04
MIN_ACT = 0.01
FV_MAX = FV_N + (FV_N - 1.0) / (7.56 * FV_K)  # asymptote of the lengthening branch

MUSCLES = ("HFL", "GLU", "HAM", "RF", "VAS", "BFSH")


def force_length(l_ce: np.ndarray, l_opt: np.ndarray) -> np.ndarray:
    """CE force-length factor, dimensionless."""
    return np.exp(FL_C * np.abs((l_ce / l_opt - 1.0) / FL_W) ** 3)


def force_velocity(v: np.ndarray, v_max: float = VMAX_LOPT) -> np.ndarray:
    """CE force-velocity factor from the lengthening speed ``v`` in l_opt/s (negative: shortening)."""
    v = np.asarray(v, dtype=np.float64)
    short = (v_max + v) / (v_max - FV_K * v)
    vl = np.maximum(v, 0.0)
    lengthen = FV_N + (FV_N - 1.0) * (vl - v_max) / (7.56 * FV_K * vl + v_max)
    return np.where(v <= 0.0, np.maximum(short, 0.0), lengthen)


def inverse_force_velocity(f: np.ndarray, v_max: float = VMAX_LOPT) -> np.ndarray:
    """Lengthening speed (l_opt/s) at which the CE gives the force-velocity factor ``f``.

    ``f`` is clipped to [0, 0.999·FV_MAX]; ``f = 0`` gives ``-v_max``.
    """
    f = np.clip(f, 0.0, 0.999 * FV_MAX)
    short = v_max * (f - 1.0) / (1.0 + FV_K * f)
    lengthen = v_max * (f - 1.0) / ((FV_N - 1.0) + 7.56 * FV_K * (FV_N - f))
    return np.where(f <= 1.0, short, lengthen)


def _secant(f: np.ndarray, v_max: float) -> np.ndarray:
    """``v(f) / (f - 1)`` of :func:`inverse_force_velocity`, the slope of the secant from ``f = 1``
    (l_opt/s per unit of f), in closed form."""
    f = np.clip(f, 0.0, 0.999 * FV_MAX)
    return np.where(f <= 1.0, v_max / (1.0 + FV_K * f), v_max / ((FV_N - 1.0) + 7.56 * FV_K * (FV_N - f)))


def tendon_force(l_se: np.ndarray, l_slack: np.ndarray, f_max: np.ndarray) -> np.ndarray:
    """Series-elastic (tendon) force, N."""
    e = np.maximum(l_se - l_slack, 0.0) / (l_slack * EPS_REF)
    return f_max * e * e


def tendon_length(force: np.ndarray, l_slack: np.ndarray, f_max: np.ndarray) -> np.ndarray:
    """Tendon length that carries ``force`` (inverse of :func:`tendon_force`), m."""
    return l_slack * (1.0 + EPS_REF * np.sqrt(np.maximum(force, 0.0) / f_max))


def activation_step(a: np.ndarray, stim: np.ndarray, dt: float, tau: float = TAU_ACT_S) -> np.ndarray:
    """Activation after ``dt`` of first-order excitation-contraction dynamics (exact for constant S)."""
    return a + (stim - a) * (1.0 - np.exp(-dt / tau))


@dataclasses.dataclass(frozen=True)
class MuscleParams:
    """Per-muscle constants, each ``(nmuscle,)``: F_max (N), l_opt, l_slack (m), v_max (l_opt/s)."""

    f_max: np.ndarray
    l_opt: np.ndarray
    l_slack: np.ndarray
    v_max: np.ndarray


def passive_forces(l_ce: np.ndarray, p: MuscleParams) -> tuple[np.ndarray, np.ndarray]:
    """Parallel (PE) and buffer (BE) elastic forces, N."""
    pe = p.f_max * (np.maximum(l_ce - p.l_opt, 0.0) / (p.l_opt * FL_W)) ** 2
    be = p.f_max * (np.maximum(p.l_opt * (1.0 - FL_W) - l_ce, 0.0) / (p.l_opt * FL_W / 2.0)) ** 2
    return pe, be


def ce_velocity(
    a: np.ndarray, l_ce: np.ndarray, l_mtu: np.ndarray, p: MuscleParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CE velocity (m/s, lengthening positive) from the force balance, the tendon force (N) and the
    ODE's stiffness ``λ`` (1/s): the secant slope of the velocity towards force balance (v = 0)
    times the tendon stiffness, ``λ = (v / (f - 1)) k_se / (a F_max f_l)``,
    ``f`` the force-velocity factor the balance asks for (unclipped)."""
    f_se = tendon_force(l_mtu - l_ce, p.l_slack, p.f_max)
    pe, be = passive_forces(l_ce, p)
    denom = np.maximum(a, MIN_ACT) * p.f_max * np.maximum(force_length(l_ce, p.l_opt), 1e-3)
    f = (f_se - pe + be) / denom
    v_n = inverse_force_velocity(f, p.v_max)
    v = v_n * p.l_opt
    # secant slope v / (f - 1) with the unclipped f: beyond the curve's ends the step then still
    # moves the CE by the length that restores force balance
    inside = (f >= 0.0) & (f <= 0.999 * FV_MAX)
    sec = np.where(inside, _secant(f, p.v_max), v_n / np.where(inside, 2.0, f - 1.0))
    # d f_se / d l_se (quadratic tendon) and the chain rule through f
    k_se = 2.0 * p.f_max * np.maximum(l_mtu - l_ce - p.l_slack, 0.0) / (p.l_slack * EPS_REF) ** 2
    lam = sec * p.l_opt * k_se / denom
    return v, f_se, lam


def ce_step(
    a: np.ndarray, l_ce: np.ndarray, l_mtu: np.ndarray, p: MuscleParams, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance the CE length by ``dt``; returns (new l_ce, CE velocity, tendon force before the step)."""
    v, f_se, lam = ce_velocity(a, l_ce, l_mtu, p)
    l_new = l_ce + dt * v / (1.0 + dt * lam)
    # the CE cannot be longer than the whole unit minus a slack tendon, nor shorter than 1 % of l_opt
    l_new = np.minimum(np.maximum(l_new, 0.01 * p.l_opt), l_mtu - 0.5 * p.l_slack)
    return l_new, v, f_se


def isometric_ce_length(a: np.ndarray, l_mtu: np.ndarray, p: MuscleParams, iters: int = 40) -> np.ndarray:
    """CE length at which an isometric unit (v = 0) is in force balance at activation ``a`` (bisection)."""
    lo = np.broadcast_to(0.3 * p.l_opt, np.shape(l_mtu)).astype(np.float64)
    hi = np.minimum(l_mtu - p.l_slack, 2.0 * p.l_opt) * np.ones_like(lo)
    hi = np.maximum(hi, lo + 1e-9)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pe, be = passive_forces(mid, p)
        excess = tendon_force(l_mtu - mid, p.l_slack, p.f_max) - (a * p.f_max * force_length(mid, p.l_opt) + pe - be)
        # excess > 0: the tendon pulls harder than the CE holds: the CE must be longer
        lo = np.where(excess > 0, mid, lo)
        hi = np.where(excess > 0, hi, mid)
    return 0.5 * (lo + hi)


# --- the six muscles of a leg on the virtual hip and knee (Geyer & Herr 2010, Song & Geyer 2015)
DEG = np.pi / 180.0
HUMAN_MASS_KG = 80.0  # body mass of the human model the forces come from
_F_MAX_HUMAN = np.array([2000.0, 1500.0, 3000.0, 1200.0, 6000.0, 350.0])
L_OPT = np.array([0.11, 0.11, 0.10, 0.08, 0.08, 0.12])
L_SLACK = np.array([0.10, 0.13, 0.31, 0.35, 0.23, 0.10])
# hip: constant moment arm r_H; sign +1 extends the joint, -1 flexes it, 0 does not span it
HIP_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, 0.0, 0.0])
HIP_ARM = np.array([0.08, 0.08, 0.08, 0.08, 0.0, 0.0])
HIP_RHO = np.array([0.5, 0.5, 0.5, 0.3, 0.0, 0.0])
HIP_REF = np.array([160.0, 120.0, 150.0, 170.0, 180.0, 180.0]) * DEG
# knee: moment arm r0 cos(phi - phi_max)
KNEE_SIGN = np.array([0.0, 0.0, -1.0, 1.0, 1.0, -1.0])
KNEE_ARM = np.array([0.0, 0.0, 0.05, 0.06, 0.06, 0.04])
KNEE_RHO = np.array([0.0, 0.0, 0.7, 0.5, 0.7, 0.7])
KNEE_MAX = np.array([180.0, 180.0, 180.0, 165.0, 165.0, 180.0]) * DEG
KNEE_REF = np.array([180.0, 180.0, 180.0, 125.0, 125.0, 160.0]) * DEG


def leg_muscles(mass_kg: float) -> MuscleParams:
    """The six muscles, forces scaled from the 80 kg human model to a body of ``mass_kg``."""
    return MuscleParams(
        f_max=_F_MAX_HUMAN * (mass_kg / HUMAN_MASS_KG),
        l_opt=L_OPT.copy(),
        l_slack=L_SLACK.copy(),
        v_max=np.full(6, VMAX_LOPT),
    )


_HIP = slice(0, 4)  # HFL, GLU, HAM, RF span the hip
_KNEE = slice(2, 6)  # HAM, RF, VAS, BFSH span the knee
_HIP_DL = -(HIP_SIGN * HIP_RHO * HIP_ARM)[_HIP]  # MTU length change per rad of hip angle
_KNEE_DL = -(KNEE_SIGN * KNEE_RHO * KNEE_ARM)[_KNEE]
_KNEE_SIN_REF = np.sin(KNEE_REF - KNEE_MAX)[_KNEE]
#: beyond this from the angle of maximal moment arm a knee muscle's moment arm stays 0
KNEE_ARM_RANGE = 0.5 * np.pi


def knee_arm_angle(phi_knee: np.ndarray, phi_max: np.ndarray) -> np.ndarray:
    """``phi_knee - phi_max`` clipped to ±``KNEE_ARM_RANGE``: the moment arm ``r0 cos`` of it
    never changes sign (an extensor never flexes the knee), and the length ``∫ r`` stays monotone."""
    return np.clip(phi_knee - phi_max, -KNEE_ARM_RANGE, KNEE_ARM_RANGE)


def knee_moment_arm(phi_knee: np.ndarray) -> np.ndarray:
    """Knee moment arms ``(..., 6)`` (m, ≥ 0) at virtual knee angles ``(...)``."""
    return KNEE_ARM * np.cos(knee_arm_angle(np.asarray(phi_knee)[..., None], KNEE_MAX))


_HIP_TAU = (HIP_SIGN * HIP_ARM)[_HIP]
_KNEE_TAU = (KNEE_SIGN * KNEE_ARM)[_KNEE]


def mtu_length(phi_hip: np.ndarray, phi_knee: np.ndarray, p: MuscleParams) -> np.ndarray:
    """Muscle-tendon lengths ``(..., 6)`` from virtual hip and knee angles ``(...)`` (rad, 180° straight).

    Each unit has ``l_opt + l_slack`` at its reference angles; an extensor shortens as its joint
    extends, by ``rho`` times the moment arm integrated over the angle.
    """
    out = np.empty(np.shape(phi_hip) + (6,))
    out[...] = p.l_opt + p.l_slack
    out[..., _HIP] += _HIP_DL * (phi_hip[..., None] - HIP_REF[_HIP])
    out[..., _KNEE] += _KNEE_DL * (np.sin(knee_arm_angle(phi_knee[..., None], KNEE_MAX[_KNEE])) - _KNEE_SIN_REF)
    return out


def joint_torques(force: np.ndarray, phi_knee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Virtual hip and knee torques (N m, extension positive) of muscle forces ``(..., 6)``."""
    tau_h = (_HIP_TAU * force[..., _HIP]).sum(-1)
    tau_k = (_KNEE_TAU * np.cos(knee_arm_angle(phi_knee[..., None], KNEE_MAX[_KNEE])) * force[..., _KNEE]).sum(-1)
    return tau_h, tau_k
