"""The batched VNMC: virtual leg, muscles, reflexes, delays and the series-elastic torque loop.

**Virtual leg.** ATRIAS's leg has a leg angle and a leg length but no knee of its own; the VNMC
drives a virtual human-like leg with the same hip-to-foot line: two segments of
``L_v = 0.42 m`` (the virtual leg is straight at ``2 L_v = 0.84 m``; the robot stands on a
0.73-0.80 m leg, a virtual knee of 121-144°, see ``geometry``). With ``φ`` the leg angle relative to the torso
(foot backward positive) and ``l`` the leg length (``l = 2·0.5·cos(knee/2)``, ``φ = thigh + knee/2``),
the virtual joint angles (180° straight, extension positive) are

    δ = arccos(l / (2 L_v)),    φ_K = π - 2 δ,    φ_H = π + φ - δ,

so the virtual knee angle is a function of the leg length only and the virtual hip angle of the
leg angle (and, by δ, the length). Virtual work gives the leg-space generalized forces of the
virtual joint torques ``τ_H``, ``τ_K``:

    τ_φ = τ_H,    F_l = (τ_H + 2 τ_K) / (2 L_v sin δ)    (axial, lengthening positive),

and ATRIAS's two segment torques (motor A's thigh segment ``a_A``, motor B's shin ``a_B``, both
relative to the torso, ``φ = (a_A + a_B)/2``, ``l = 2 L cos((a_B - a_A)/2)``):

    τ_A = τ_φ / 2 + F_l L sin(knee/2),    τ_B = τ_φ / 2 - F_l L sin(knee/2).

The virtual knee has a soft flexion stop below 75° (``geometry.knee_stop_torque``), added to
``τ_K``. These are the desired spring torques of the series-elastic actuators; the spring-torque loop of
``legs.spring_torque_command`` turns them into motor commands, as for the reactive controller.
The leg length is clipped to ``2 L_v cos 1°`` before the mapping and ``|F_l|`` to 3000 N near the
straight virtual leg.

**Sensing.** Foot contact from the foot height (kinematics; on the boom each hip's own height), leg load from the spring
deflections (axial spring force over ``m g``), trunk pitch and rate, CoM speed low-passed with a
0.1 s time constant (as the reactive controller).

**Delays.** The knee muscles' (VAS, BFSH) stimulations reach them ``5 ms`` late (a ring buffer
of ticks), which delays every knee reflex loop by exactly that; hip and biarticular muscles act
without delay.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers import legs
from dogbo.sim.controllers.vnmc import handover, reflex
from dogbo.sim.controllers.vnmc import muscle as mu
from dogbo.sim.controllers.vnmc import params as P
from dogbo.sim.controllers.vnmc.geometry import (
    MIN_DELTA_RAD,
    VIRTUAL_SEGMENT_M,
    knee_stop_torque,
    segment_torques,
    virtual_leg,
)
from dogbo.sim.robot import (
    BOOM_RADIUS_M,
    GRAVITY_MPS2,
    LEG_SIDES,
    PIVOT_HEIGHT_M,
    SPRING_STIFFNESS_NM_PER_RAD,
    PlanarState,
    Robot,
)

KNEE_DELAY_S = 0.005
VELOCITY_FILTER_S = 0.1
CONTACT_ON_M = 0.002  # foot bottom within 2 mm of the ground: touchdown
CONTACT_OFF_M = 0.005  # foot bottom above 5 mm: lift-off
MIN_SWING_S = 0.1  # a swing lasts at least this long before a touchdown counts
KNEE_MUSCLES = (reflex.VAS, reflex.BFSH)


class DelayLine:
    """Ring buffer that returns what was pushed ``n`` pushes ago (the initial value before that).

    ``push(x)`` stores ``x`` (shape ``(nsim, ...)``) and returns the value of ``n`` pushes earlier;
    ``n = 0`` returns ``x`` itself. ``select(keep)`` drops simulations.
    """

    def __init__(self, n: int, initial: np.ndarray):
        self.n = int(n)
        self.buf = np.repeat(np.asarray(initial, dtype=np.float64)[None], max(self.n, 1), axis=0)
        self.i = 0

    def push(self, x: np.ndarray) -> np.ndarray:
        if self.n == 0:
            return x
        out = self.buf[self.i].copy()
        self.buf[self.i] = x
        self.i = (self.i + 1) % self.n
        return out

    def select(self, keep: np.ndarray) -> None:
        self.buf = self.buf[:, keep]


class VNMController:
    """The 50-D virtual neuromuscular controller for ``nsim`` simulations of one robot.

    ``params``: multipliers ``nsim x 50`` in [0.75, 1.25] (validated by the caller's ParamSpace).
    :meth:`control` maps the batch's planar state to motor commands ``nsim x nu``;
    :meth:`start_state` is the cached handover state every episode starts from.
    """

    def __init__(self, robot: Robot, params: np.ndarray):
        params = np.asarray(params, dtype=np.float64)
        if params.ndim != 2 or params.shape[1] != len(P.NAMES):
            raise ValueError(f"VNMController takes {len(P.NAMES)} multipliers, nsim x 50; got {params.shape}")
        self.params = params
        self.robot = robot
        self.dt = robot.dt
        self.c = robot.com_offset_m
        self.weight = robot.mass_kg * GRAVITY_MPS2
        self.mp = mu.leg_muscles(robot.mass_kg)
        self.g = reflex.Gains(P.physical(params))
        n = params.shape[0]
        self.rows = np.arange(n)
        h = handover.handover(robot)
        self._handover = h
        rep = lambda a: np.repeat(np.asarray(a)[None], n, axis=0)  # noqa: E731
        self.stance = rep(h.stance).astype(bool)  # (n, 2)
        self.t_swing = rep(h.t_swing).astype(np.float64)
        self.clear = ~self.stance.copy()
        self.hold_k = np.zeros((n, 2), bool)
        self.stop_l = np.zeros((n, 2), bool)
        self.prep = np.zeros((n, 2), bool)
        self.xd_avg = np.full(n, h.com_speed)
        self.act = rep(h.act)  # (n, 2, 6)
        self.l_ce = rep(h.l_ce)
        self.stim = rep(h.act)
        self.f_mtu = rep(h.force)
        nd = int(round(KNEE_DELAY_S / self.dt))
        self.knee_delay = DelayLine(nd, self.stim[..., KNEE_MUSCLES])
        self.u = np.zeros((n, robot.model.nu))
        # on the boom: hip height of each leg = z - Δr sin(β), sin(β) = (pivot - z) / R
        dr = np.array([-robot.model.body(f"hip_{side}").pos[1] for side in LEG_SIDES])
        self.hip_dz = -dr / BOOM_RADIUS_M

    def start_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The handover state ``(qpos, qvel)`` (the reactive controller after 10 steps)."""
        return self._handover.qpos.copy(), self._handover.qvel.copy()

    def select(self, keep: np.ndarray) -> None:
        """Keep only the simulations where ``keep`` is true."""
        for name in (
            "params",
            "stance",
            "t_swing",
            "clear",
            "hold_k",
            "stop_l",
            "prep",
            "xd_avg",
            "act",
            "l_ce",
            "stim",
            "f_mtu",
            "u",
        ):
            setattr(self, name, getattr(self, name)[keep])
        self.g = reflex.Gains(self.g.phys[keep])
        self.knee_delay.select(keep)
        self.rows = np.arange(self.params.shape[0])

    def control(self, s: PlanarState) -> np.ndarray:
        dt, g = self.dt, self.g
        pitch = s.pitch[:, None]
        # --- kinematics of the real and the virtual leg
        a_a = pitch + s.thigh
        a_b = a_a + s.knee
        px, pz = legs.foot_position(a_a, a_b)
        # hip height per leg: on the boom the two hips sit at different radii, so a pitched boom
        # holds them at different heights (mm, but enough to miss a touchdown)
        hip_z = s.z[:, None] + self.hip_dz * (PIVOT_HEIGHT_M - s.z[:, None]) if self.robot.boom else s.z[:, None]
        foot_h = hip_z + pz - legs.FOOT_RADIUS_M
        half = 0.5 * s.knee
        length = 2 * legs.L_SEG * np.cos(half)
        dlength = -legs.L_SEG * np.sin(half) * s.kneed
        phi_rel = s.thigh + half
        delta, phi_h, phi_k = virtual_leg(length, phi_rel)
        sin_d = np.sin(delta)
        ddelta = np.where(delta > MIN_DELTA_RAD, -dlength / (2 * VIRTUAL_SEGMENT_M * sin_d), 0.0)
        dphi_k = -2.0 * ddelta
        alpha = 0.5 * np.pi + pitch + phi_rel
        dalpha = s.pitchd[:, None] + s.thighd + 0.5 * s.kneed
        # leg load from the spring deflections: axial spring force over body weight
        tau_sa = SPRING_STIFFNESS_NM_PER_RAD * (s.rotor_a - s.thigh)
        tau_sb = SPRING_STIFFNESS_NM_PER_RAD * (s.rotor_b - s.thigh - s.knee)
        f_leg = (tau_sa - tau_sb) / (2.0 * legs.L_SEG * np.maximum(np.sin(half), 0.05))

        # --- CoM speed, foot-placement target
        sin_p, cos_p = np.sin(s.pitch), np.cos(s.pitch)
        com_x_rel = self.c * sin_p
        com_xd = s.xd + self.c * cos_p * s.pitchd
        self.xd_avg += (com_xd - self.xd_avg) * (dt / VELOCITY_FILTER_S)

        # --- contact and gait phases
        self.t_swing += dt
        touchdown = ~self.stance & (foot_h <= CONTACT_ON_M) & (self.t_swing >= MIN_SWING_S)
        liftoff = self.stance & (foot_h > CONTACT_OFF_M)
        if touchdown.any() or liftoff.any():
            self.stance = (self.stance | touchdown) & ~liftoff
            self.t_swing[liftoff] = 0.0
            self.clear = (self.clear | liftoff) & ~touchdown
            for name in ("hold_k", "stop_l", "prep"):
                setattr(self, name, getattr(self, name) & ~touchdown & ~liftoff)
        stance = self.stance
        load = np.where(stance, np.clip(f_leg / self.weight, 0.0, 1.0), 0.0)
        load_c = load[:, ::-1]
        double = stance.all(1, keepdims=True)
        trail = stance & double & (alpha > alpha[:, ::-1])
        csw = ~stance[:, ::-1]
        # stance-foot-to-CoM distance: from the (most loaded) stance leg
        st_leg = np.argmax(np.where(stance, 1.0 + load, 0.0), axis=1)
        d = com_x_rel - px[self.rows, st_leg]
        alpha_tgt = g.alpha0 + g.alpha_cd * d[:, None] + g.alpha_cv * self.xd_avg[:, None]
        phi_k_clr = np.pi - 2.0 * np.arccos(
            np.clip(reflex.CLEARANCE_FRACTION * g.l_clr / (2 * VIRTUAL_SEGMENT_M), 0.0, 1.0)
        )
        delta_prep = 0.5 * (np.pi - g.sw_prep_knee)
        phi_h_tgt = np.pi + (alpha_tgt - 0.5 * np.pi - pitch) - delta_prep
        swing = ~stance
        # swing sub-phases
        self.hold_k |= swing & self.clear & (length < reflex.CLEARANCE_FRACTION * g.l_clr)
        self.clear &= ~self.hold_k
        self.stop_l |= swing & (alpha < alpha_tgt + g.sw_alpha_del)
        self.hold_k &= ~(swing & (alpha < alpha_tgt))
        self.prep |= swing & self.stop_l & (dalpha > g.sw_dalpha_del)

        sens = dict(
            theta=pitch,
            dtheta=s.pitchd[:, None],
            alpha=alpha,
            dalpha=dalpha,
            alpha_tgt=alpha_tgt,
            phi_h=phi_h,
            phi_h_tgt=phi_h_tgt,
            phi_k=phi_k,
            dphi_k=dphi_k,
            phi_k_clr=phi_k_clr,
            load=load,
            load_c=load_c,
        )
        phases = dict(
            stance=stance,
            trail=trail,
            csw=csw,
            clear=self.clear & swing,
            hold_k=self.hold_k & swing,
            stop_l=self.stop_l & swing,
            prep=self.prep & swing,
        )
        f_vas = self.f_mtu[..., reflex.VAS] / self.mp.f_max[reflex.VAS]
        stim = reflex.stimulations(g, sens, phases, self.stim, f_vas)
        self.stim = stim
        applied = stim.copy()
        applied[..., KNEE_MUSCLES] = self.knee_delay.push(stim[..., KNEE_MUSCLES])

        # --- muscles: activation, contraction, forces, joint torques
        self.act = mu.activation_step(self.act, applied, dt)
        l_mtu = mu.mtu_length(phi_h, phi_k, self.mp)
        self.l_ce, _, f_se = mu.ce_step(self.act, self.l_ce, l_mtu, self.mp, dt)
        self.f_mtu = f_se
        tau_h, tau_k = mu.joint_torques(f_se, phi_k)
        tau_k = tau_k + knee_stop_torque(phi_k, dphi_k)
        tau_a, tau_b = segment_torques(tau_h, tau_k, delta, s.knee)

        # --- series-elastic torque loop
        ua = legs.spring_torque_command(tau_a, s.rotor_a - s.thigh, s.rotor_ad - s.thighd)
        ub = legs.spring_torque_command(tau_b, s.rotor_b - s.thigh - s.knee, s.rotor_bd - s.thighd - s.kneed)
        self.u[:, self.robot.act_a] = ua
        self.u[:, self.robot.act_b] = ub
        return self.u
