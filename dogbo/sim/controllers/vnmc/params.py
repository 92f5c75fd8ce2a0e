"""The 50 parameters of the VNMC: multipliers in [0.75, 1.25] on named nominal values (SPEC §3.2).

``NOMINAL`` holds the values a multiplier of 1 stands for: SPEC §3.2's values (``SPEC_VALUE``)
times the tuning factors ``TUNING`` found for this robot (see docs/simulation.md), in the units of ``UNITS`` (angles in
radians, angular rates in rad/s, stimulations dimensionless, reflex gains in stimulation per unit of
the sensed quantity). ``GROUPS`` gives the SPEC's grouping (1 + 3 + 1 + 19 + 24 + 2).
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers.params import ParamSpace
from dogbo.sim.controllers.vnmc.geometry import FORMER_SEGMENT_M, VIRTUAL_SEGMENT_M

DEG = np.pi / 180.0

# (name, SPEC §3.2 value, unit, meaning)
TABLE: tuple[tuple[str, float, str, str], ...] = (
    # balance (1)
    ("theta_ref", 10.0 * DEG, "rad", "trunk lean reference (forward positive)"),
    # foot placement (3): alpha_tgt = alpha0 + alpha_cd d + alpha_cv v
    ("alpha0", 70.0 * DEG, "rad", "swing-leg target angle from the forward horizontal"),
    ("alpha_cd", -5.0 * DEG, "rad/m", "target-angle gain on the stance-foot-to-CoM distance"),
    ("alpha_cv", -5.0 * DEG, "rad s/m", "target-angle gain on the CoM forward speed"),
    # swing-leg clearance (1)
    ("l_clr", 2 * 0.462, "m", "clearance length: the swing knee flexes until the leg is shorter than 0.85 l_clr"),
    # stance (19)
    ("st_pre_hfl", 0.05, "1", "stance pre-stimulation HFL"),
    ("st_pre_glu", 0.05, "1", "stance pre-stimulation GLU"),
    ("st_pre_ham", 0.05, "1", "stance pre-stimulation HAM"),
    ("st_pre_rf", 0.01, "1", "stance pre-stimulation RF"),
    ("st_pre_vas", 0.08, "1", "stance pre-stimulation VAS"),
    ("st_pre_bfsh", 0.02, "1", "stance pre-stimulation BFSH"),
    ("st_vas_force", 1.1, "1/F_max", "compliant leg: VAS positive force feedback gain (per F_max of VAS)"),
    ("st_knee_guard", 175.0 * DEG, "rad", "knee over-extension guard: virtual knee angle where it starts"),
    ("st_guard_vas", 10.0, "1/rad", "knee guard: VAS inhibition per rad beyond the guard angle"),
    ("st_guard_bfsh", 5.0, "1/rad", "knee guard: BFSH excitation per rad beyond the guard angle"),
    ("st_hfl_theta", 1.0, "1/rad", "trunk balance: HFL gain on the trunk pitch error"),
    ("st_hfl_dtheta", 0.3, "s/rad", "trunk balance: HFL gain on the trunk pitch rate"),
    ("st_glu_theta", 1.0, "1/rad", "trunk balance: GLU gain on the trunk pitch error"),
    ("st_glu_dtheta", 0.3, "s/rad", "trunk balance: GLU gain on the trunk pitch rate"),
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
    ("sw_hfl_dalpha", 0.5, "s/rad", "hip reflex: HFL gain on the leg-angle rate"),
    ("sw_glu_alpha", 0.5, "1/rad", "hip reflex: GLU gain on the leg-angle overshoot alpha_tgt - alpha"),
    ("sw_glu_dalpha", 0.5, "s/rad", "hip reflex: GLU gain on the forward leg-angle rate"),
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
    (
        "tr_swing",
        1.0,
        "1",
        "double support: swing hip/knee reflexes of the trailing leg grow with the leading leg's load",
    ),
)

NAMES = tuple(t[0] for t in TABLE)
SPEC_VALUE = np.array([t[1] for t in TABLE])

# Tuning of the nominal for this robot, as factors on SPEC's values (docs/simulation.md, 'The 50
# parameters'): a hand-tuned stage (10 values) times a CMA-ES stage (scripts/tune_vnmc.py) that
# scored candidates by their own 5 s walks on hardware and no_boom and by a Sobol sample of the
# [0.75, 1.25] box around them.
HAND_TUNING = {
    "theta_ref": 0.05,
    "alpha0": 1.05,
    "alpha_cv": 2.0,
    "st_vas_force": 1.05,
    "st_hfl_theta": 10.0,
    "st_hfl_dtheta": 5.0,
    "st_glu_theta": 10.0,
    "st_glu_dtheta": 5.0,
    "sw_hfl_dalpha": 0.3,
    "sw_glu_dalpha": 0.3,
}
CMA_TUNING = np.array(
    [
        1.204,
        1.060,
        0.875,
        1.049,
        0.857,
        0.678,
        0.878,
        1.079,
        1.063,
        0.951,
        0.904,
        1.069,
        1.194,
        0.894,
        0.948,
        1.415,
        1.604,
        1.041,
        1.039,
        0.719,
        0.922,
        0.889,
        1.507,
        1.321,
        1.010,
        0.849,
        0.843,
        1.228,
        1.468,
        0.662,
        1.142,
        0.833,
        0.799,
        1.042,
        1.000,
        0.999,
        1.272,
        0.943,
        1.301,
        0.874,
        1.186,
        1.229,
        0.668,
        0.937,
        0.986,
        1.196,
        1.276,
        0.987,
        1.452,
        1.036,
    ]
)
# The virtual leg's segment went from 0.48 m to 0.42 m (geometry.py): the clearance length, a
# length of the virtual leg, scales with it.
GEOMETRY_TUNING = {"l_clr": VIRTUAL_SEGMENT_M / FORMER_SEGMENT_M}
# A second CMA-ES stage on the 0.42 m leg (scripts/tune_vnmc.py --levels hardware no_boom
# simple_gears --seconds 10, the objective punishing falls, the flight stop and the speed error),
# started from a hand-found walker (swing leg stop and stance preparation later in the swing,
# sw_alpha_del x0.6, sw_dalpha_del x2, a stance-preparation knee of x0.75, l_clr x0.9: the
# earlier values extended the swing knee right after lift-off and the foot scuffed under the
# hip), then a robust stage from that nominal (--seconds 6 --robust 24 --perturbed 8
# --check-seconds 4: each candidate also scored by 24 points of the [0.75, 1.25] box around it and 8
# hardware robots perturbed +-20 %): factors on the above.
CMA2_TUNING = np.array(
    [
        0.884676,
        0.942286,
        0.730417,
        0.924491,
        0.89981,
        0.857579,
        1.36022,
        0.92629,
        1.29435,
        0.664136,
        1.30631,
        0.744076,
        1.15537,
        1.054,
        1.54172,
        1.14816,
        0.990263,
        0.716046,
        1.11022,
        0.644755,
        0.938332,
        1.00545,
        1.16164,
        1.55061,
        1.12266,
        0.925847,
        1.3704,
        0.84659,
        0.7693,
        1.15854,
        0.801512,
        1.07506,
        0.717828,
        1.49418,
        1.29966,
        1.55304,
        1.11378,
        0.498968,
        0.687938,
        1.43729,
        1.66555,
        1.81791,
        0.901806,
        0.998888,
        0.990972,
        1.20082,
        0.768282,
        1.16801,
        1.70131,
        0.914807,
    ]
)
TUNING = (
    np.array([HAND_TUNING.get(t[0], 1.0) * GEOMETRY_TUNING.get(t[0], 1.0) for t in TABLE]) * CMA_TUNING * CMA2_TUNING
)
NOMINAL = SPEC_VALUE * TUNING
UNITS = tuple(t[2] for t in TABLE)
MEANING = tuple(t[3] for t in TABLE)
GROUPS = {
    "balance": 1,
    "foot placement": 3,
    "swing-leg clearance": 1,
    "stance": 19,
    "swing": 24,
    "stance-swing transition": 2,
}
assert len(NAMES) == 50 == sum(GROUPS.values())
INDEX = {n: i for i, n in enumerate(NAMES)}

LOWER_MULT, UPPER_MULT = 0.75, 1.25
SPACE = ParamSpace(
    "50d",
    NAMES,
    tuple("x nominal" for _ in NAMES),
    np.full(50, LOWER_MULT),
    np.full(50, UPPER_MULT),
    np.ones(50),
    NAMES,
)


def physical(mult: np.ndarray) -> np.ndarray:
    """Physical values ``nsim x 50`` from multipliers ``nsim x 50``."""
    return np.asarray(mult, dtype=np.float64) * NOMINAL
