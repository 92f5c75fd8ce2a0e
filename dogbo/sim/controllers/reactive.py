"""Reactive stepping controller (Raibert-style virtual leg), 5-D and 9-D, batched over sims.

SPEC §3.1. Parameters ``x = [k_placement, T_step, Cd, kpt, kdt, theta_des, z_des, kpz, kdz]``
in physical units; the 5-D controller searches the first five and fixes the rest.

Per tick, for every simulation at once:

* **Foot placement**: the swing foot lands at
  ``x_f = Cd·d + ½·T_s·ẋ_avg + k_placement·(ẋ_avg - ẋ_des)`` ahead of the CoM, clipped to
  ±0.45 m; ``d`` is the stance-foot-to-CoM distance, ``T_s`` the measured last stance time
  (≥ 0.2 s), ``ẋ_avg`` the CoM velocity low-passed with a 0.1 s time constant.
* **Swing**: cubic in x from lift-off to ``x_f`` over ``T_step``; cubic in height to a 0.15 m apex
  at ``T/2``, then down to 5 cm below the ground; the first step lasts ``T_step/2``. Tracked by a
  PD on the segment angles from inverse kinematics.
* **Stance**: ``F_z = m g + kpz (z_des - z) - kdz ż``;
  ``F_x = -kpt (θ - θ_des) - kdt θ̇ + F_z x / z`` clipped to ±0.5 F_z; torques ``-Jᵀ F``.
* **Switching**: touchdown of the swing foot after 60 % of the swing (or at 1.5·T); the load
  moves from the old to the new stance leg over 30 ms.
* **Series-elastic torque loop**: motor command from desired and measured spring torque.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import legs
from dogbo.sim.controllers.params import ParamSpace
from dogbo.sim.robot import GRAVITY_MPS2, PlanarState, Robot

NAMES = ("k_placement", "t_step_s", "cd", "kpt", "kdt", "theta_des_rad", "z_des_m", "kpz", "kdz")
UNITS = ("s", "s", "1", "N/rad", "N s/rad", "rad", "m", "N/m", "N s/m")
LOWER = np.array([0.0, 0.1, 0.0, -1000.0, -200.0, -0.3927, 0.7, 1000.0, 100.0])
UPPER = np.array([1.0, 0.7, 0.1, -200.0, -50.0, 0.7854, 1.2, 3500.0, 350.0])
# k_placement nominal 0.5 (reference: 0.1): see docs/simulation.md, 'Nominal parameters'
NOMINAL = np.array([0.5, 0.3, 0.0, -1000.0, -150.0, 0.0, 0.95, 3000.0, 300.0])

#: bump when a change of this module changes a simulated number (it keys the 5d/9d maps)
VERSION = 1

SPACES = {
    "5d": ParamSpace("5d", NAMES, UNITS, LOWER, UPPER, NOMINAL, NAMES[:5]),
    "9d": ParamSpace("9d", NAMES, UNITS, LOWER, UPPER, NOMINAL, NAMES),
}

TARGET_SPEED_MPS = 1.0
PLACEMENT_LIMIT_M = 0.45  # l0 cos 60°
MIN_STANCE_S = 0.2
VELOCITY_FILTER_S = 0.1
SWING_APEX_M = 0.15
SWING_END_M = -0.05
TOUCHDOWN_AFTER = 0.6  # fraction of the swing before touchdown may end it
SWING_TIMEOUT = 1.5  # fraction of the swing after which the legs switch regardless
LOAD_BLEND_S = 0.03
FX_RATIO_LIMIT = 0.5
LEG_GUARD_M = 0.02  # stance force fades to zero over the last 2 cm before the leg-length limit
SWING_KP, SWING_KD = 600.0, 30.0  # N m/rad, N m s/rad on each segment angle


def smooth(s: np.ndarray) -> np.ndarray:
    """Cubic ease 3s² - 2s³ on s clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


class ReactiveController:
    """The reactive stepping controller for ``nsim`` simulations of one robot.

    ``params`` holds all nine parameters, ``nsim x 9``, physical units (see ``SPACES`` for the
    5-D/9-D boxes). Call :meth:`control` each tick with the batch's planar state; it returns the
    motor commands ``nsim x 4`` in the robot's actuator order.
    """

    def __init__(self, robot: Robot, params: np.ndarray):
        params = np.asarray(params, dtype=np.float64)
        if params.ndim != 2 or params.shape[1] != len(NAMES):
            raise ValueError(f"ReactiveController takes all {len(NAMES)} parameters, nsim x 9; got {params.shape}")
        self.params = params
        self.robot = robot
        self.dt = robot.dt
        self.c = robot.com_offset_m
        self.weight = robot.mass_kg * GRAVITY_MPS2
        n = params.shape[0]
        (self.k_place, self.t_step, self.cd, self.kpt, self.kdt, self.theta_des, self.z_des, self.kpz, self.kdz) = (
            params.T.copy()
        )
        self.rows = np.arange(n)
        self.stance = np.ones(n, dtype=np.int64)  # right leg (1) starts in stance
        self.t_swing = np.zeros(n)
        self.t_stance_last = np.full(n, 0.3)
        self.first = np.ones(n, dtype=bool)
        self.xd_avg = np.full(n, TARGET_SPEED_MPS)
        self.swing_x0 = np.full(n, np.nan)  # lift-off foot x (rel. hip), set on first tick
        self.swing_h0 = np.zeros(n)
        self.t_blend = np.full(n, LOAD_BLEND_S)  # the start has the load on the stance leg
        self.u = np.zeros((n, robot.model.nu))

    def select(self, keep: np.ndarray) -> None:
        """Keep only the simulations where ``keep`` is true (the others stopped)."""
        for name in (
            "k_place",
            "t_step",
            "cd",
            "kpt",
            "kdt",
            "theta_des",
            "z_des",
            "kpz",
            "kdz",
            "stance",
            "t_swing",
            "t_blend",
            "t_stance_last",
            "first",
            "xd_avg",
            "swing_x0",
            "swing_h0",
            "u",
        ):
            setattr(self, name, getattr(self, name)[keep])
        self.rows = np.arange(self.stance.shape[0])

    def control(self, s: PlanarState) -> np.ndarray:
        rows, st = self.rows, self.stance
        sw = 1 - st
        dt = self.dt
        sin_p, cos_p = np.sin(s.pitch), np.cos(s.pitch)
        com_x_rel, com_z_rel = self.c * sin_p, self.c * cos_p  # CoM relative to the hip
        com_xd = s.xd + self.c * cos_p * s.pitchd
        com_zd = s.zd - self.c * sin_p * s.pitchd
        self.xd_avg += (com_xd - self.xd_avg) * (dt / VELOCITY_FILTER_S)

        a_a = s.pitch[:, None] + s.thigh  # (n, 2)
        a_b = a_a + s.knee
        px, pz = legs.foot_position(a_a, a_b)
        foot_h = s.z[:, None] + pz - legs.FOOT_RADIUS_M  # foot bottom height above ground

        # --- phase: touchdown of the swing foot or timeout switches the legs
        self.t_swing += dt
        self.t_blend += dt
        t_cur = np.where(self.first, 0.5 * self.t_step, self.t_step)
        phase = self.t_swing / t_cur
        init = np.isnan(self.swing_x0)
        if init.any():
            self.swing_x0[init] = px[rows[init], sw[init]]
            self.swing_h0[init] = foot_h[rows[init], sw[init]]
        touchdown = ((phase >= TOUCHDOWN_AFTER) & (foot_h[rows, sw] <= 0.002)) | (phase >= SWING_TIMEOUT)
        if touchdown.any():
            td = touchdown
            self.t_stance_last[td] = np.maximum(self.t_swing[td], MIN_STANCE_S)
            st = np.where(td, sw, st)
            sw = 1 - st
            self.stance = st
            self.t_swing[td] = 0.0
            self.t_blend[td] = 0.0
            self.first[td] = False
            self.swing_x0[td] = px[rows[td], sw[td]]
            self.swing_h0[td] = foot_h[rows[td], sw[td]]
            t_cur = np.where(self.first, 0.5 * self.t_step, self.t_step)
            phase = self.t_swing / t_cur

        # --- stance forces on the stance leg
        x_st = com_x_rel - px[rows, st]
        z_st = np.maximum(com_z_rel - pz[rows, st], 0.1)
        com_z = s.z + com_z_rel
        fz = self.weight + self.kpz * (self.z_des - com_z) - self.kdz * com_zd
        # leg-length guard: the stance leg stops pushing as it nears its 0.95 m limit
        length = np.hypot(px[rows, st], pz[rows, st])
        guard = np.clip((legs.LEG_MAX_M - length) / LEG_GUARD_M, 0.0, 1.0)
        fz = np.maximum(fz, 0.0) * guard
        fx = -self.kpt * (s.pitch - self.theta_des) - self.kdt * s.pitchd + fz * x_st / z_st
        fx = np.clip(fx, -FX_RATIO_LIMIT * fz, FX_RATIO_LIMIT * fz)
        ta_st, tb_st = legs.force_to_torque(a_a[rows, st], a_b[rows, st], fx, fz)
        # old stance leg keeps part of the load while the new one takes it over
        w = np.clip(self.t_blend / LOAD_BLEND_S, 0.0, 1.0)
        ta_old, tb_old = legs.force_to_torque(a_a[rows, sw], a_b[rows, sw], fx, fz)

        # --- swing trajectory to the foot-placement target
        stance_foot_x = px[rows, st] - com_x_rel  # relative to the CoM
        xf = (
            self.cd * (-stance_foot_x)
            + 0.5 * self.t_stance_last * self.xd_avg
            + self.k_place * (self.xd_avg - TARGET_SPEED_MPS)
        )
        xf = np.clip(xf, -PLACEMENT_LIMIT_M, PLACEMENT_LIMIT_M) + com_x_rel  # relative to the hip
        sx = smooth(phase)
        x_des = self.swing_x0 + (xf - self.swing_x0) * sx
        up = 2.0 * phase
        h_des = np.where(
            phase <= 0.5,
            self.swing_h0 + (SWING_APEX_M - self.swing_h0) * smooth(up),
            SWING_APEX_M + (SWING_END_M - SWING_APEX_M) * smooth(up - 1.0),
        )
        pz_des = h_des + legs.FOOT_RADIUS_M - s.z
        aa_d, ab_d = legs.inverse_kinematics(x_des, pz_des)
        aad = s.pitchd + s.thighd[rows, sw]
        abd = aad + s.kneed[rows, sw]
        ta_sw = SWING_KP * (aa_d - a_a[rows, sw]) - SWING_KD * aad
        tb_sw = SWING_KP * (ab_d - a_b[rows, sw]) - SWING_KD * abd

        tau_a = np.empty_like(a_a)
        tau_b = np.empty_like(a_b)
        tau_a[rows, st] = w * ta_st
        tau_b[rows, st] = w * tb_st
        tau_a[rows, sw] = (1.0 - w) * ta_old + w * ta_sw
        tau_b[rows, sw] = (1.0 - w) * tb_old + w * tb_sw

        # --- series-elastic torque loop
        ua = legs.spring_torque_command(tau_a, s.rotor_a - s.thigh, s.rotor_ad - s.thighd)
        ub = legs.spring_torque_command(tau_b, s.rotor_b - s.thigh - s.knee, s.rotor_bd - s.thighd - s.kneed)
        self.u[:, self.robot.act_a] = ua
        self.u[:, self.robot.act_b] = ub
        return self.u


Controller = ReactiveController  # what the controller registry builds
