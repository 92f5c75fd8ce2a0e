"""The 50 parameters of the VNMC: multipliers in [0.75, 1.25] on named nominal values (SPEC §3.2).

``NOMINAL`` holds the values a multiplier of 1 stands for (SPEC §3.2's values except the ten
marked ``tuned`` in ``SPEC_VALUE``, see docs/simulation.md), in the units of ``UNITS`` (angles in
radians, angular rates in rad/s, stimulations dimensionless, reflex gains in stimulation per unit of
the sensed quantity). ``GROUPS`` gives the SPEC's grouping (1 + 3 + 1 + 19 + 24 + 2).
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers.params import ParamSpace

DEG = np.pi / 180.0

# (name, nominal, unit, meaning)
TABLE: tuple[tuple[str, float, str, str], ...] = (
    # balance (1)
    ("theta_ref", 0.5 * DEG, "rad", "trunk lean reference (forward positive)"),
    # foot placement (3): alpha_tgt = alpha0 + alpha_cd d + alpha_cv v
    ("alpha0", 73.5 * DEG, "rad", "swing-leg target angle from the forward horizontal"),
    ("alpha_cd", -5.0 * DEG, "rad/m", "target-angle gain on the stance-foot-to-CoM distance"),
    ("alpha_cv", -10.0 * DEG, "rad s/m", "target-angle gain on the CoM forward speed"),
    # swing-leg clearance (1)
    ("l_clr", 2 * 0.462, "m", "clearance length: the swing knee flexes until the leg is shorter than 0.85 l_clr"),
    # stance (19)
    ("st_pre_hfl", 0.05, "1", "stance pre-stimulation HFL"),
    ("st_pre_glu", 0.05, "1", "stance pre-stimulation GLU"),
    ("st_pre_ham", 0.05, "1", "stance pre-stimulation HAM"),
    ("st_pre_rf", 0.01, "1", "stance pre-stimulation RF"),
    ("st_pre_vas", 0.08, "1", "stance pre-stimulation VAS"),
    ("st_pre_bfsh", 0.02, "1", "stance pre-stimulation BFSH"),
    ("st_vas_force", 1.155, "1/F_max", "compliant leg: VAS positive force feedback gain (per F_max of VAS)"),
    ("st_knee_guard", 175.0 * DEG, "rad", "knee over-extension guard: virtual knee angle where it starts"),
    ("st_guard_vas", 10.0, "1/rad", "knee guard: VAS inhibition per rad beyond the guard angle"),
    ("st_guard_bfsh", 5.0, "1/rad", "knee guard: BFSH excitation per rad beyond the guard angle"),
    ("st_hfl_theta", 10.0, "1/rad", "trunk balance: HFL gain on the trunk pitch error"),
    ("st_hfl_dtheta", 1.5, "s/rad", "trunk balance: HFL gain on the trunk pitch rate"),
    ("st_glu_theta", 10.0, "1/rad", "trunk balance: GLU gain on the trunk pitch error"),
    ("st_glu_dtheta", 1.5, "s/rad", "trunk balance: GLU gain on the trunk pitch rate"),
    ("st_glu_ham", 1.0, "1", "trunk balance: HAM copy of the GLU balance stimulation"),
    ("st_hfl_cglu", 0.1, "1", "swing-leg compensation: HFL from the swing leg's GLU stimulation"),
    ("st_hfl_cham", 0.1, "1", "swing-leg compensation: HFL from the swing leg's HAM stimulation"),
    ("st_glu_chfl", 0.1, "1", "swing-leg compensation: GLU from the swing leg's HFL stimulation"),
    ("st_glu_crf", 0.1, "1", "swing-leg compensation: GLU from the swing leg's RF stimulation"),
    # swing (24)
    ("sw_pre_hfl", 0.01, "1", "swing pre-stimulation HFL"),
    ("sw_pre_glu", 0.01, "1", "swing pre-stimulation GLU"),
    ("sw_pre_ham", 0.01, "1", "swing pre-stimulation HAM"),
    ("sw_pre_rf", 0.01, "1", "swing pre-stimulation RF"),
    ("sw_pre_vas", 0.01, "1", "swing pre-stimulation VAS"),
    ("sw_pre_bfsh", 0.02, "1", "swing pre-stimulation BFSH"),
    ("sw_alpha_del", 25.0 * DEG, "rad", "phase: the leg-stop phase starts when alpha < alpha_tgt + alpha_del"),
    ("sw_dalpha_del", -180.0 * DEG, "rad/s", "phase: stance preparation starts in leg stop once d(alpha)/dt > this"),
    ("sw_hfl_alpha", 3.0, "1/rad", "hip reflex: HFL gain on the leg-angle error alpha - alpha_tgt"),
    ("sw_hfl_dalpha", 0.15, "s/rad", "hip reflex: HFL gain on the leg-angle rate"),
    ("sw_glu_alpha", 0.5, "1/rad", "hip reflex: GLU gain on the leg-angle overshoot alpha_tgt - alpha"),
    ("sw_glu_dalpha", 0.15, "s/rad", "hip reflex: GLU gain on the forward leg-angle rate"),
    ("sw_bfsh_knee", 1.0, "1/rad", "knee reflex: BFSH flexion gain on the knee angle above clearance"),
    ("sw_rf_dknee", 0.1, "s/rad", "knee reflex: RF gain on the knee flexion rate in knee hold"),
    ("sw_rf_thr", 0.1, "rad/s", "knee reflex: flexion-rate threshold of the RF reflex"),
    ("sw_rf_vas", 0.1, "1", "knee reflex: VAS copy of the RF stimulation"),
    ("sw_bfsh_dknee", 1.0, "s/rad", "knee reflex: BFSH gain on the knee extension rate in knee hold"),
    ("sw_ham_alpha", 3.0, "1/rad", "leg stop: HAM gain on alpha_tgt + alpha_del - alpha"),
    ("sw_ham_bfsh", 0.5, "1", "leg stop: BFSH gain on the HAM stimulation above its threshold"),
    ("sw_ham_thr", 0.65, "1", "leg stop: HAM stimulation threshold of the HAM-to-BFSH pathway"),
    ("sw_prep_hfl", 0.4, "1/rad", "stance preparation: HFL gain on the hip-angle error"),
    ("sw_prep_glu", 0.4, "1/rad", "stance preparation: GLU gain on the hip-angle error"),
    ("sw_prep_knee", 175.0 * DEG, "rad", "stance preparation: virtual knee target angle"),
    ("sw_prep_vas", 0.3, "1/rad", "stance preparation: VAS gain on the knee-angle error"),
    # stance -> swing transition (2)
    ("tr_extensor", 1.0, "1", "double support: stance extensors of the trailing leg fade with the leading leg's load"),
    ("tr_swing", 1.0, "1", "double support: swing hip/knee reflexes of the trailing leg grow with the leading leg's load"),
)

# SPEC §3.2's value where the nominal above was tuned for this robot (same units)
SPEC_VALUE = {
    "theta_ref": 10.0 * DEG, "alpha0": 70.0 * DEG, "alpha_cv": -5.0 * DEG, "st_vas_force": 1.1,
    "st_hfl_theta": 1.0, "st_hfl_dtheta": 0.3, "st_glu_theta": 1.0, "st_glu_dtheta": 0.3,
    "sw_hfl_dalpha": 0.5, "sw_glu_dalpha": 0.5,
}

NAMES = tuple(t[0] for t in TABLE)
NOMINAL = np.array([t[1] for t in TABLE])
UNITS = tuple(t[2] for t in TABLE)
MEANING = tuple(t[3] for t in TABLE)
GROUPS = {"balance": 1, "foot placement": 3, "swing-leg clearance": 1, "stance": 19, "swing": 24,
          "stance-swing transition": 2}
assert len(NAMES) == 50 == sum(GROUPS.values())
INDEX = {n: i for i, n in enumerate(NAMES)}

LOWER_MULT, UPPER_MULT = 0.75, 1.25
SPACE = ParamSpace("50d", NAMES, tuple("x nominal" for _ in NAMES), np.full(50, LOWER_MULT),
                   np.full(50, UPPER_MULT), np.ones(50), NAMES)


def physical(mult: np.ndarray) -> np.ndarray:
    """Physical values ``nsim x 50`` from multipliers ``nsim x 50``."""
    return np.asarray(mult, dtype=np.float64) * NOMINAL
