"""Reactive stepping controller (Raibert-style, the reference's "RC" controller), 5-D and 9-D.

SPEC §3.1. Parameters ``x = [k_placement, T_step, Cd, kpt, kdt, theta_des, z_des, kpz, kdz]``
in physical units; the 5-D controller searches the first five and fixes the rest. Behaviour as the
reference's model defines it (docs/reference_robot.md, sections 1-6), per 1 ms tick and per
simulation:

* **Contact and stance switching**: each leg's vertical ground force is estimated from its spring
  deflections (no contact sensor) and drives a flight / touchdown / loaded / take-off state
  machine (0.3 and 0.5 body weights). Entering touchdown ("EnteringStance", one tick late) of either
  leg counts a step and, after the first 0.1 s, swaps the stance and swing roles at once.
* **Target speed** 0 until the first counted step, then 1 m/s.
* **Foot placement**, re-evaluated every tick:
  ``x_f = Cd·d + ½·max(T_s, 0.2)·ẋ_avg + k_placement·(ẋ_avg - ẋ_des)`` ahead of the CoM, clipped to
  ±0.45 m; ``d`` the CoM's distance ahead of the stance foot, ``T_s`` the previous step's duration,
  ``ẋ_avg`` a 30 ms moving average of the CoM velocity.
* **Swing**: cubic in x from the lift-off position (relative to the CoM) to the current ``x_f``
  over ``T_step``; cubic in height to a 0.15 m apex at ``T/2``, then down to 5 cm below the ground;
  the first swing starts from 0.2 m and lasts ``T_step/2``. Tracked by a PD on the motor (gear)
  angles, 2500 N m/rad and 145 N m s/rad, with the reflected rotor inertia times the target's
  angular acceleration (from its horizontal part) as feed-forward, sent directly as motor torque.
* **Stance**: ``F_z = max(0.2 m g, m g + kpz (z_des - z) - kdz ż)``;
  ``F_x = -kpt (θ - θ_des) - kdt θ̇ + F_z,meas x / z`` clipped to ±0.5 ``F_z,meas`` (the stance
  leg's estimated vertical force); spring torques ``-Jᵀ F`` through the series-elastic torque loop
  ``u = τ_s + 10 (τ_d - τ_s) + 0.186 (τ̇_d - τ̇_s)`` (``τ̇_d`` a filtered difference).

The per-tick work is one compiled loop over the batch (numba), so a tick costs about the same
for 10 simulations as the MuJoCo step does.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from dogbo.sim.controllers.legs import FOOT_RADIUS_M
from dogbo.sim.controllers.params import ParamSpace
from dogbo.sim.robot import (
    BOOM_RADIUS_M,
    GRAVITY_MPS2,
    PIVOT_HEIGHT_M,
    SEGMENT_LENGTH_M,
    SPRING_STIFFNESS_NM_PER_RAD,
    PlanarState,
    Robot,
)

NAMES = ("k_placement", "t_step_s", "cd", "kpt", "kdt", "theta_des_rad", "z_des_m", "kpz", "kdz")
UNITS = ("s", "s", "1", "N/rad", "N s/rad", "rad", "m", "N/m", "N s/m")
LOWER = np.array([0.0, 0.1, 0.0, -1000.0, -200.0, -0.3927, 0.7, 1000.0, 100.0])
UPPER = np.array([1.0, 0.7, 0.1, -200.0, -50.0, 0.7854, 1.2, 3500.0, 350.0])
NOMINAL = np.array([0.1, 0.3, 0.0, -1000.0, -150.0, 0.0, 0.95, 3000.0, 300.0])  # the reference's

#: bump when a change of this module changes a simulated number (it keys the 5d/9d maps)
VERSION = 2

SPACES = {
    "5d": ParamSpace("5d", NAMES, UNITS, LOWER, UPPER, NOMINAL, NAMES[:5]),
    "9d": ParamSpace("9d", NAMES, UNITS, LOWER, UPPER, NOMINAL, NAMES),
}

TARGET_SPEED_MPS = 1.0
PLACEMENT_LIMIT_M = 0.45  # l0 cos 60°
MIN_STEP_S = 0.2  # floor of the previous step's duration in the placement law
FIRST_STEP_S = 0.25  # the previous step's duration before two steps were counted
VELOCITY_AVERAGE_TICKS = 30
NO_TOGGLE_S = 0.1  # legs never switch before this time
SWING_APEX_M = 0.15
SWING_END_M = -0.05
FIRST_SWING_START_M = 0.2
CONTROL_MASS_KG = 66.34  # the reference controller's mass: robot and half the boom
CONTACT_BW, LOADED_BW = 0.3, 0.5  # contact state machine thresholds, body weights
FX_RATIO_LIMIT = 0.5
FZ_MIN_BW = 0.2
SWING_KP, SWING_KD = 2500.0, 145.0  # N m/rad, N m s/rad on each motor angle
ROTOR_INERTIA_REFLECTED = 3.75  # kg m², the swing feed-forward's inertia
SEA_K_CONTROLLER = 3637.25  # N m/rad, the torque loop's spring constant
SEA_KP, SEA_KD = 10.0, 0.186
SEA_FILTER_HZ = 80.0  # two-pole filter on the desired torque's rate
LEG_COMMAND_MAX_M = 1.0
# motor (gear) angle limits relative to the torso, rad: front (A) and back (B) bar
BAR_A_LIMITS = (np.deg2rad(-82.0), np.deg2rad(14.8))
BAR_B_LIMITS = (np.deg2rad(-15.0), np.deg2rad(82.4))
BAR_LIMIT_ZONE = np.deg2rad(5.0)

# contact states of each leg
FLIGHT, TOUCHDOWN, LOADED, TAKEOFF = 0, 1, 2, 3


@numba.njit(cache=True, fastmath=False)
def _tick(
    t,
    dt,
    k_tick,
    prm,
    c,
    weight,
    pitch,
    pitchd,
    hip_z,
    hip_xd,
    hip_zd,
    thigh,
    knee,
    rotor_a,
    rotor_b,
    rotor_ad,
    rotor_bd,
    thighd,
    kneed,
    stance,
    cstate,
    pending,
    step_count,
    t_last,
    t_prev_step,
    x0,
    vbuf,
    vsum,
    taud_prev,
    filt,
    mode_prev,
    act_a,
    act_b,
    u,
):
    """One control tick of every simulation (see the module docstring); writes ``u`` (nsim x nu)."""
    n = prm.shape[0]
    lseg = SEGMENT_LENGTH_M
    foot_r = FOOT_RADIUS_M
    k_spring = SPRING_STIFFNESS_NM_PER_RAD  # the force estimate's spring constant (the model's)
    w_f = 2.0 * math.pi * SEA_FILTER_HZ
    a_f = dt * w_f / (1.0 + dt * w_f)
    slot = k_tick % VELOCITY_AVERAGE_TICKS
    px = np.empty(2)
    pz = np.empty(2)
    aa = np.empty(2)
    ab = np.empty(2)
    fz_est = np.empty(2)
    for i in range(n):
        k_place, t_step, cd, kpt, kdt, th_des, z_des, kpz, kdz = (
            prm[i, 0],
            prm[i, 1],
            prm[i, 2],
            prm[i, 3],
            prm[i, 4],
            prm[i, 5],
            prm[i, 6],
            prm[i, 7],
            prm[i, 8],
        )
        p = pitch[i]
        sp = math.sin(p)
        cp = math.cos(p)
        cxr = c * sp  # CoM relative to the hip
        czr = c * cp
        com_xd = hip_xd[i] + c * cp * pitchd[i]
        com_zd = hip_zd[i] - c * sp * pitchd[i]
        com_z = hip_z[i] + czr
        vsum[i] += com_xd - vbuf[i, slot]
        vbuf[i, slot] = com_xd
        xd_avg = vsum[i] / VELOCITY_AVERAGE_TICKS

        # legs: kinematics and the vertical ground force their springs carry
        entered = False
        for leg in range(2):
            a1 = p + thigh[i, leg]
            a2 = a1 + knee[i, leg]
            aa[leg] = a1
            ab[leg] = a2
            s1, c1, s2, c2 = math.sin(a1), math.cos(a1), math.sin(a2), math.cos(a2)
            px[leg] = -lseg * (s1 + s2)
            pz[leg] = -lseg * (c1 + c2)
            ta = k_spring * (rotor_a[i, leg] - thigh[i, leg])
            tb = k_spring * (rotor_b[i, leg] - thigh[i, leg] - knee[i, leg])
            den = lseg * math.sin(a1 - a2)
            fz = (c1 * tb - c2 * ta) / den if abs(den) > 1e-6 else 0.0
            fz = max(fz, 0.0)
            fz_est[leg] = fz
            load = fz / weight
            if pending[i, leg]:
                entered = True
                pending[i, leg] = False
            s = cstate[i, leg]
            if s == FLIGHT:
                if load > CONTACT_BW:
                    cstate[i, leg] = TOUCHDOWN
                    pending[i, leg] = True  # EnteringStance, seen one tick later
            elif s == TOUCHDOWN:
                if load > LOADED_BW:
                    cstate[i, leg] = LOADED
                elif load < CONTACT_BW:
                    cstate[i, leg] = FLIGHT
            elif s == LOADED:
                if load < CONTACT_BW:
                    cstate[i, leg] = TAKEOFF
            else:
                cstate[i, leg] = FLIGHT
        if entered:
            if t > NO_TOGGLE_S:
                stance[i] = 1 - stance[i]
            step_count[i] += 1
            if step_count[i] >= 2:
                t_prev_step[i] = t - t_last[i]
            t_last[i] = t
            x0[i] = px[1 - stance[i]] - cxr
        st = stance[i]
        sw = 1 - st

        # swing target: foot relative to the CoM (x) and above the ground (z)
        first = step_count[i] == 1
        tt = 0.5 * t_step if first else t_step
        z0 = FIRST_SWING_START_M if first else 0.0
        s_t = min(t - t_last[i], tt)
        xd_des = TARGET_SPEED_MPS if step_count[i] > 0 else 0.0
        d = cxr - px[st]
        xf = cd * d + 0.5 * max(t_prev_step[i], MIN_STEP_S) * xd_avg + k_place * (xd_avg - xd_des)
        xf = min(max(xf, -PLACEMENT_LIMIT_M), PLACEMENT_LIMIT_M)
        if s_t < tt:
            r = s_t / tt
            h, hd, hdd = r * r * (3.0 - 2.0 * r), 6.0 * r * (1.0 - r) / tt, (6.0 - 12.0 * r) / (tt * tt)
        else:
            h, hd, hdd = 1.0, 0.0, 0.0
        xt = x0[i] + (xf - x0[i]) * h
        xtd = (xf - x0[i]) * hd
        xtdd = (xf - x0[i]) * hdd
        half_t = 0.5 * tt
        if s_t <= half_t:
            r = s_t / half_t
            zt = z0 + (SWING_APEX_M - z0) * r * r * (3.0 - 2.0 * r)
            ztd = (SWING_APEX_M - z0) * 6.0 * r * (1.0 - r) / half_t
        else:
            r = min((s_t - half_t) / half_t, 1.0)
            zt = SWING_APEX_M + (SWING_END_M - SWING_APEX_M) * r * r * (3.0 - 2.0 * r)
            ztd = (SWING_END_M - SWING_APEX_M) * 6.0 * r * (1.0 - r) / half_t
        # inverse kinematics of the target, relative to the hip
        pxd = xt + cxr
        pzd = zt + foot_r - hip_z[i]
        length = min(math.hypot(pxd, pzd), LEG_COMMAND_MAX_M)
        phi = math.atan2(-pxd, -pzd)
        half = math.acos(length / (2.0 * lseg))
        qa = phi - half - p
        qb = phi + half - p
        # target rates from the foot's target velocity (z against the moving hip); feed-forward
        # from its horizontal acceleration, no vertical part
        vx, vz = xtd, ztd - hip_zd[i]
        sa, ca, sb, cb = math.sin(qa + p), math.cos(qa + p), math.sin(qb + p), math.cos(qb + p)
        den = lseg * math.sin(qa - qb)
        if abs(den) > 0.02:
            qad = (vx * sb + vz * cb) / den
            qbd = -(vx * sa + vz * ca) / den
            qadd = (xtdd * sb) / den
            qbdd = -(xtdd * sa) / den
        else:
            qad = qbd = qadd = qbdd = 0.0
        lo, hi = BAR_A_LIMITS
        qa = min(max(qa, lo), hi)
        if (qa < lo + BAR_LIMIT_ZONE and qad < 0.0) or (qa > hi - BAR_LIMIT_ZONE and qad > 0.0):
            qad = 0.0
            qadd = 0.0
        lo, hi = BAR_B_LIMITS
        qb = min(max(qb, lo), hi)
        if (qb < lo + BAR_LIMIT_ZONE and qbd < 0.0) or (qb > hi - BAR_LIMIT_ZONE and qbd > 0.0):
            qbd = 0.0
            qbdd = 0.0
        u_sw_a = SWING_KP * (qa - rotor_a[i, sw]) + SWING_KD * (qad - rotor_ad[i, sw]) + ROTOR_INERTIA_REFLECTED * qadd
        u_sw_b = SWING_KP * (qb - rotor_b[i, sw]) + SWING_KD * (qbd - rotor_bd[i, sw]) + ROTOR_INERTIA_REFLECTED * qbdd

        # stance forces and the spring torques that make them
        fz_cmd = max(FZ_MIN_BW * weight, weight + kpz * (z_des - com_z) - kdz * com_zd)
        fzm = fz_est[st]
        xs = cxr - px[st]
        fx = -kpt * (p - th_des) - kdt * pitchd[i] + fzm * xs / max(com_z, 0.1)
        fx = min(max(fx, -FX_RATIO_LIMIT * fzm), FX_RATIO_LIMIT * fzm)
        tds = (
            lseg * (math.cos(aa[st]) * fx - math.sin(aa[st]) * fz_cmd),
            lseg * (math.cos(ab[st]) * fx - math.sin(ab[st]) * fz_cmd),
        )
        if mode_prev[i] != st:  # roles changed: the torque loop's rate filter starts afresh
            for j in range(2):
                taud_prev[i, j] = tds[j]
                filt[i, j, 0] = 0.0
                filt[i, j, 1] = 0.0
            mode_prev[i] = st
        for j in range(2):
            raw = (tds[j] - taud_prev[i, j]) / dt
            taud_prev[i, j] = tds[j]
            filt[i, j, 0] += a_f * (raw - filt[i, j, 0])
            filt[i, j, 1] += a_f * (filt[i, j, 0] - filt[i, j, 1])
        defl_a = rotor_a[i, st] - thigh[i, st]
        defl_b = rotor_b[i, st] - thigh[i, st] - knee[i, st]
        rate_a = rotor_ad[i, st] - thighd[i, st]
        rate_b = rotor_bd[i, st] - thighd[i, st] - kneed[i, st]
        tsa = SEA_K_CONTROLLER * defl_a
        tsb = SEA_K_CONTROLLER * defl_b
        u_st_a = tsa + SEA_KP * (tds[0] - tsa) + SEA_KD * (filt[i, 0, 1] - SEA_K_CONTROLLER * rate_a)
        u_st_b = tsb + SEA_KP * (tds[1] - tsb) + SEA_KD * (filt[i, 1, 1] - SEA_K_CONTROLLER * rate_b)
        u[i, act_a[st]] = u_st_a
        u[i, act_b[st]] = u_st_b
        u[i, act_a[sw]] = u_sw_a
        u[i, act_b[sw]] = u_sw_b


@numba.njit(cache=True)
def _planar(q, v, boom, root, legs_idx):
    """The planar state of :meth:`dogbo.sim.robot.Robot.planar` from ``qpos``/``qvel`` rows;
    ``legs_idx`` = (thigh, knee, rotor_a, rotor_b) x (left, right) indices."""
    n = q.shape[0]
    pitch, pitchd, z, xd, zd = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    legs_q = np.empty((4, n, 2))
    legs_v = np.empty((4, n, 2))
    for i in range(n):
        if boom:
            beta = q[i, root[1]]
            radius = BOOM_RADIUS_M * math.cos(beta)
            z[i] = PIVOT_HEIGHT_M - BOOM_RADIUS_M * math.sin(beta)
            xd[i] = radius * v[i, root[0]]
            zd[i] = -radius * v[i, root[1]]
        else:
            z[i] = PIVOT_HEIGHT_M + q[i, root[1]]
            xd[i] = v[i, root[0]]
            zd[i] = v[i, root[1]]
        pitch[i] = q[i, root[2]]
        pitchd[i] = v[i, root[2]]
        for a in range(4):
            for leg in range(2):
                legs_q[a, i, leg] = q[i, legs_idx[a, leg]]
                legs_v[a, i, leg] = v[i, legs_idx[a, leg]]
    return pitch, pitchd, z, xd, zd, legs_q, legs_v


class ReactiveController:
    """The reactive stepping controller for ``nsim`` simulations of one robot.

    ``params`` holds all nine parameters, ``nsim x 9``, physical units (see ``SPACES`` for the
    5-D/9-D boxes). Call :meth:`control` once per tick, in order from t = 0, with the batch's planar
    state; it returns the motor commands ``nsim x nu`` in the robot's actuator order (N m,
    output side, before the motors' clamp).

    Attributes a caller may read, ``(nsim,)``: ``stance`` (0 left, 1 right), ``step_count``
    (touchdowns counted, either leg) and ``t_last_step`` (time of the last, s).
    """

    _STATE = (
        "params",
        "stance",
        "cstate",
        "pending",
        "step_count",
        "t_last_step",
        "t_prev_step",
        "x0",
        "vbuf",
        "vsum",
        "taud_prev",
        "filt",
        "mode_prev",
        "u",
    )

    def __init__(self, robot: Robot, params: np.ndarray):
        params = np.asarray(params, dtype=np.float64)
        if params.ndim != 2 or params.shape[1] != len(NAMES):
            raise ValueError(f"ReactiveController takes all {len(NAMES)} parameters, nsim x 9; got {params.shape}")
        if not np.all(np.isfinite(params)):
            raise ValueError("ReactiveController parameters contain NaN or inf")
        self.params = np.ascontiguousarray(params)
        self.robot = robot
        self.dt = robot.dt
        self.c = robot.com_offset_m
        self.weight = CONTROL_MASS_KG * GRAVITY_MPS2
        n = params.shape[0]
        self.k = 0  # ticks done
        self.stance = np.ones(n, dtype=np.int64)  # the right leg starts as the stance leg
        self.cstate = np.zeros((n, 2), dtype=np.int64)
        self.pending = np.zeros((n, 2), dtype=np.bool_)
        self.step_count = np.zeros(n, dtype=np.int64)
        self.t_last_step = np.zeros(n)
        self.t_prev_step = np.full(n, FIRST_STEP_S)
        self.x0 = np.zeros(n)
        self.vbuf = np.zeros((n, VELOCITY_AVERAGE_TICKS))
        self.vsum = np.zeros(n)
        self.taud_prev = np.zeros((n, 2))
        self.filt = np.zeros((n, 2, 2))
        self.mode_prev = np.full(n, -1, dtype=np.int64)
        self.u = np.zeros((n, robot.model.nu))
        self._root = np.ascontiguousarray(robot.root, dtype=np.int64)
        self._legs_idx = np.array([robot.thigh, robot.knee, robot.rotor_a, robot.rotor_b], dtype=np.int64)
        self._act_a = np.ascontiguousarray(robot.act_a, dtype=np.int64)
        self._act_b = np.ascontiguousarray(robot.act_b, dtype=np.int64)

    def select(self, keep: np.ndarray) -> None:
        """Keep only the simulations where ``keep`` is true (the others stopped)."""
        for name in self._STATE:
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[keep]))

    def control(self, s: PlanarState) -> np.ndarray:
        """Motor commands ``nsim x nu`` for the batch's planar state ``s``."""
        f = np.ascontiguousarray
        return self._run(
            f(s.pitch),
            f(s.pitchd),
            f(s.z),
            f(s.xd),
            f(s.zd),
            f(s.thigh),
            f(s.knee),
            f(s.rotor_a),
            f(s.rotor_b),
            f(s.rotor_ad),
            f(s.rotor_bd),
            f(s.thighd),
            f(s.kneed),
        )

    def control_q(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """As :meth:`control`, from the batch's ``qpos``/``qvel`` rows (``nsim x nq``) directly."""
        pitch, pitchd, z, xd, zd, lq, lv = _planar(qpos, qvel, self.robot.boom, self._root, self._legs_idx)
        return self._run(pitch, pitchd, z, xd, zd, lq[0], lq[1], lq[2], lq[3], lv[2], lv[3], lv[0], lv[1])

    def _run(self, pitch, pitchd, z, xd, zd, thigh, knee, rotor_a, rotor_b, rotor_ad, rotor_bd, thighd, kneed):
        _tick(
            self.k * self.dt,
            self.dt,
            self.k,
            self.params,
            self.c,
            self.weight,
            pitch,
            pitchd,
            z,
            xd,
            zd,
            thigh,
            knee,
            rotor_a,
            rotor_b,
            rotor_ad,
            rotor_bd,
            thighd,
            kneed,
            self.stance,
            self.cstate,
            self.pending,
            self.step_count,
            self.t_last_step,
            self.t_prev_step,
            self.x0,
            self.vbuf,
            self.vsum,
            self.taud_prev,
            self.filt,
            self.mode_prev,
            self._act_a,
            self._act_b,
            self.u,
        )
        self.k += 1
        return self.u


Controller = ReactiveController  # what the controller registry builds
