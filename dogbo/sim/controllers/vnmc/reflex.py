"""Reflex laws of the VNMC: muscle stimulations from sensed state and gait phase, batched.

Arrays are ``(nsim, 2)`` per leg (left, right) and ``(nsim, 2, 6)`` per muscle (HFL, GLU, HAM,
RF, VAS, BFSH); parameters are ``(nsim, 1)`` columns of the physical values (see ``params.TABLE``).
All stimulations are clipped to [0.01, 1].

Stance (leg on the ground):

* pre-stimulations;
* compliant leg: ``S_VAS += G_VAS · F_VAS / F_max,VAS`` (positive force feedback);
* knee over-extension guard beyond ``φ_K0``: ``S_VAS -= k_VAS (φ_K - φ_K0)+``,
  ``S_BFSH += k_BFSH (φ_K - φ_K0)+``;
* trunk balance, scaled by the leg's load: ``S_HFL += load·[-k_p (θ - θ_ref) - k_d θ̇]+``,
  ``S_GLU += load·[k_p (θ - θ_ref) + k_d θ̇]+``, ``S_HAM += k_GLU→HAM ·`` (GLU's balance part);
* swing-leg compensation while the other leg swings: ``S_HFL += g₁ S_GLU,c + g₂ S_HAM,c``,
  ``S_GLU += g₃ S_HFL,c + g₄ S_RF,c`` (``c``: the other leg, previous tick);
* stance→swing transition (trailing leg in double support): its VAS/GLU/HAM stance reflexes are
  scaled by ``(1 - k_tr,ext · load_c)+`` and its swing hip reflex and knee-clearance reflex are
  switched in with weight ``min(k_tr,sw · load_c, 1)``, ``load_c`` the leading leg's load.

Swing (leg in the air), with phases clearance → knee hold → leg stop → stance preparation:

* pre-stimulations;
* hip: ``S_HFL += [k (α - α_tgt) + k_d α̇]+``, ``S_GLU += [k (α_tgt - α) - k_d α̇]+``;
* knee, clearance (lift-off until the leg is shorter than ``0.85 l_clr``):
  ``S_BFSH += k (φ_K - φ_K,clr)+`` with ``φ_K,clr`` the virtual knee angle of that length;
* knee hold (until the leg reaches ``α_tgt``): ``S_RF += k (-φ̇_K - thr)+``, ``S_VAS += k_RF→VAS S_RF``,
  ``S_BFSH += k φ̇_K+``;
* leg stop (``α < α_tgt + α_del``): ``S_HAM += k (α_tgt + α_del - α)+``,
  ``S_BFSH += k (S_HAM - thr)+``;
* stance preparation (in leg stop once ``α̇ > α̇_del``): hip to the angle that puts the leg at
  ``α_tgt`` with the knee at ``φ_K,prep`` (``S_HFL``, ``S_GLU`` proportional), knee extension
  ``S_VAS += k (φ_K,prep - φ_K)+``.
"""

from __future__ import annotations

import numpy as np

from dogbo.sim.controllers.vnmc.params import INDEX

HFL, GLU, HAM, RF, VAS, BFSH = range(6)
MIN_STIM, MAX_STIM = 0.01, 1.0
CLEARANCE_FRACTION = 0.85


def pos(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


class Gains:
    """Physical parameter columns ``(nsim, 1)`` by name, from an ``nsim x 50`` array."""

    def __init__(self, phys: np.ndarray):
        self.phys = phys
        for name, i in INDEX.items():  # column views, no copies
            setattr(self, name, phys[:, i : i + 1])


def stimulations(
    g: Gains, s: dict[str, np.ndarray], ph: dict[str, np.ndarray], stim_prev: np.ndarray, f_vas: np.ndarray
) -> np.ndarray:
    """Stimulations ``(nsim, 2, 6)`` of both legs.

    ``s`` holds per-leg sensor arrays ``(nsim, 2)``: ``theta``, ``dtheta`` (trunk pitch and rate,
    broadcast), ``alpha``, ``dalpha`` (leg angle from the forward horizontal and its rate),
    ``alpha_tgt``, ``phi_h``, ``phi_h_tgt``, ``phi_k``, ``dphi_k``, ``phi_k_clr``, ``load``,
    ``load_c`` (the other leg's load). ``ph`` holds boolean phase arrays ``(nsim, 2)``: ``stance``,
    ``trail`` (stance, trailing in double support), ``csw`` (the other leg swings), ``clear``,
    ``hold_k``, ``stop_l``, ``prep``. ``stim_prev`` are last tick's stimulations (for the
    swing-leg compensation); ``f_vas`` the VAS force per F_max.
    """
    st = ph["stance"].astype(np.float64)
    sw = 1.0 - st
    trail = ph["trail"].astype(np.float64)
    csw = ph["csw"].astype(np.float64)
    ext = 1.0 - trail * (1.0 - pos(1.0 - g.tr_extensor * s["load_c"]))  # 1 except trailing
    swin = trail * np.minimum(g.tr_swing * s["load_c"], 1.0)  # swing reflexes in the trailing leg
    out = np.empty(stim_prev.shape)
    c = stim_prev[:, ::-1, :]  # the other leg's stimulations

    # --- stance
    err = s["theta"] - g.theta_ref
    bal_hfl = s["load"] * pos(-g.st_hfl_theta * err - g.st_hfl_dtheta * s["dtheta"])
    bal_glu = s["load"] * pos(g.st_glu_theta * err + g.st_glu_dtheta * s["dtheta"])
    guard = pos(s["phi_k"] - g.st_knee_guard)
    st_hfl = g.st_pre_hfl + bal_hfl + csw * (g.st_hfl_cglu * c[..., GLU] + g.st_hfl_cham * c[..., HAM])
    st_glu = g.st_pre_glu + ext * bal_glu + csw * (g.st_glu_chfl * c[..., HFL] + g.st_glu_crf * c[..., RF])
    st_ham = g.st_pre_ham + ext * g.st_glu_ham * bal_glu
    st_rf = g.st_pre_rf + 0.0 * s["load"]
    st_vas = g.st_pre_vas + ext * g.st_vas_force * f_vas - g.st_guard_vas * guard
    st_bfsh = g.st_pre_bfsh + g.st_guard_bfsh * guard

    # --- swing reflexes (also the trailing stance leg, weighted by swin)
    e_a = s["alpha"] - s["alpha_tgt"]
    hip_hfl = pos(g.sw_hfl_alpha * e_a + g.sw_hfl_dalpha * s["dalpha"])
    hip_glu = pos(-g.sw_glu_alpha * e_a - g.sw_glu_dalpha * s["dalpha"])
    clear = ph["clear"].astype(np.float64)
    hold_k = ph["hold_k"].astype(np.float64)
    stop_l = ph["stop_l"].astype(np.float64)
    prep = ph["prep"].astype(np.float64)
    knee_clr = g.sw_bfsh_knee * pos(s["phi_k"] - s["phi_k_clr"])
    sw_rf = g.sw_pre_rf + hold_k * g.sw_rf_dknee * pos(-s["dphi_k"] - g.sw_rf_thr)
    sw_ham = g.sw_pre_ham + stop_l * g.sw_ham_alpha * pos(s["alpha_tgt"] + g.sw_alpha_del - s["alpha"])
    e_h = s["phi_h"] - s["phi_h_tgt"]
    sw_hfl = g.sw_pre_hfl + hip_hfl + prep * g.sw_prep_hfl * pos(e_h)
    sw_glu = g.sw_pre_glu + hip_glu + prep * g.sw_prep_glu * pos(-e_h)
    sw_vas = (
        g.sw_pre_vas + g.sw_rf_vas * (sw_rf - g.sw_pre_rf) + prep * g.sw_prep_vas * pos(g.sw_prep_knee - s["phi_k"])
    )
    sw_bfsh = (
        g.sw_pre_bfsh
        + clear * knee_clr
        + hold_k * g.sw_bfsh_dknee * pos(s["dphi_k"])
        + g.sw_ham_bfsh * pos(sw_ham - g.sw_ham_thr)
    )

    out[..., HFL] = st * (st_hfl + swin * hip_hfl) + sw * sw_hfl
    out[..., GLU] = st * (st_glu + swin * hip_glu) + sw * sw_glu
    out[..., HAM] = st * st_ham + sw * sw_ham
    out[..., RF] = st * st_rf + sw * sw_rf
    out[..., VAS] = st * st_vas + sw * sw_vas
    out[..., BFSH] = st * (st_bfsh + swin * knee_clr) + sw * sw_bfsh
    return np.clip(out, MIN_STIM, MAX_STIM)
