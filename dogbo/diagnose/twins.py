"""Blind-benchmark twins: "real" copies of a model with one hidden effect, and their recordings.

A twin is the nominal MJCF with one effect drawn from a seed: its class, target and a magnitude
log-uniform over a plausible range (scaled to the model: joint torques, inertias, the model
timestep), or no effect at all (a clean twin), or backlash (a second coaxial hinge with a small
range, which no candidate of the library can express). Recordings are closed-loop: a controller
acts on noisy measurements of the twin, and the file holds the noisy states of the nominal model's
DoFs and the commands the controller sent. The twin steps at the model's (recording-matched)
timestep, so integration error is not part of the hidden effect.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable

import mujoco
import numpy as np

from dogbo.diagnose.candidates import dof_inertia, ground_geoms, ground_values, root_joint
from dogbo.diagnose.model_modifier import apply_effect, element
from dogbo.diagnose.names import index, label
from dogbo.diagnose.recordings import Recording

CLASSES = (
    "clean",
    "frictionloss",
    "damping",
    "armature",
    "mass",
    "actuator_gain",
    "actuator_delay",
    "actuator_lag",
    "ground_stiffness",
    "ground_damping",
    "ground_friction",
    "backlash",
)
SIGMA_QPOS = 1e-4  # rad or m: a fine encoder
SIGMA_QVEL = 1e-2  # rad/s or m/s: a differentiated encoder

Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass
class Hidden:
    """The hidden effect of a twin: class, MuJoCo target, nominal and true value (reported units)."""

    kind: str
    target: str | None = None
    nominal: float | None = None
    value: float | None = None
    size: float | None = None  # magnitude relative to its scale (for detection-limit curves)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def hinge_joints(model: mujoco.MjModel) -> list[int]:
    """Non-root hinge joints: the targets of joint effects and backlash."""
    return [
        j
        for j in range(model.njnt)
        if not root_joint(model, j) and model.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_HINGE)
    ]


def joint_torque_scale(model: mujoco.MjModel, j: int) -> float:
    """Peak actuator torque on joint ``j`` (or the model's largest actuator if it is not actuated)."""
    peak = np.abs(model.actuator_gear[:, 0]) * np.abs(model.actuator_ctrlrange).max(1)
    peak = np.where(
        model.actuator_forcelimited.astype(bool), np.minimum(peak, np.abs(model.actuator_forcerange).max(1)), peak
    )
    on = [
        a
        for a in range(model.nu)
        if model.actuator_trntype[a] == int(mujoco.mjtTrn.mjTRN_JOINT) and model.actuator_trnid[a, 0] == j
    ]
    return float(peak[on].max() if on else peak.max())


def draw_hidden(
    model: mujoco.MjModel,
    seed: int,
    vrms: np.ndarray,
    inertia: np.ndarray,
    classes: tuple[str, ...] = CLASSES,
    stratified: bool = False,
) -> Hidden:
    """Draw a twin's hidden effect from ``seed`` (``vrms``, ``inertia``: per-DoF scales of the model).

    The class is drawn uniformly from ``classes``, or, when ``stratified``, is ``classes[seed %
    len(classes)]`` (equal counts per class over consecutive seeds); target and magnitude are
    drawn from the seed either way.
    """
    rng = np.random.default_rng(seed)
    kind = str(rng.choice(classes))
    if stratified:
        kind = classes[seed % len(classes)]
    h = float(model.opt.timestep)
    if kind == "clean":
        return Hidden("clean")
    if kind in ("frictionloss", "damping", "armature", "backlash"):
        j = int(rng.choice(hinge_joints(model)))
        name, dof = label(model, "joint", j), int(model.jnt_dofadr[j])
        if kind == "backlash":
            gap = _loguniform(rng, 0.01, 0.05)
            return Hidden("backlash", name, 0.0, gap, gap / 0.05)
        scale = joint_torque_scale(model, j)
        size = _loguniform(rng, 0.005, 0.05)
        if kind == "frictionloss":
            return Hidden(
                kind, name, float(model.dof_frictionloss[dof]), float(model.dof_frictionloss[dof] + size * scale), size
            )
        if kind == "damping":
            return Hidden(
                kind,
                name,
                float(model.dof_damping[dof]),
                float(model.dof_damping[dof] + size * scale / vrms[dof]),
                size,
            )
        size = _loguniform(rng, 0.1, 1.0)
        return Hidden(
            kind, name, float(model.dof_armature[dof]), float(model.dof_armature[dof] + size * inertia[dof]), size
        )
    if kind in ("mass", "actuator_gain"):
        size = _loguniform(rng, 0.05, 0.3)
        ratio = 1.0 + size * (1 if rng.random() < 0.5 else -1)
        if kind == "mass":
            bodies = [b for b in range(1, model.nbody) if model.body_mass[b] > 0.05 * model.body_mass.max()]
            b = int(rng.choice(bodies))
            return Hidden(
                kind, label(model, "body", b), float(model.body_mass[b]), float(model.body_mass[b] * ratio), size
            )
        a = int(rng.integers(model.nu))
        return Hidden(kind, label(model, "actuator", a), 1.0, ratio, size)
    if kind in ("actuator_delay", "actuator_lag"):
        a = int(rng.integers(model.nu))
        t = _loguniform(rng, 0.004, 0.03)
        if kind == "actuator_delay":
            t = max(1, round(t / h)) * h
        return Hidden(kind, label(model, "actuator", a), 0.0, t, t / 0.03)
    g = ground_geoms(model)[0]
    gname = label(model, "geom", g)
    tc, dr, mu = ground_values(model, g)
    if kind == "ground_stiffness":
        nominal = tc
        ratio = _loguniform(rng, 0.4, 3.0)
        value = max(nominal * ratio, 2.5 * h) if nominal > 0 else nominal / ratio  # direct form: -stiffness
        return Hidden(kind, gname, nominal, value, abs(math.log(value / nominal)))
    if kind == "ground_damping":
        nominal = dr
        ratio = _loguniform(rng, 0.3, 3.0)
        return Hidden(kind, gname, nominal, nominal * ratio, abs(math.log(ratio)))
    nominal = mu
    ratio = _loguniform(rng, 0.15, 0.6)
    return Hidden("ground_friction", gname, nominal, nominal * ratio, abs(math.log(ratio)))


def add_backlash(spec: mujoco.MjSpec, model: mujoco.MjModel, joint: str, gap: float) -> None:
    """A second hinge, coaxial with ``joint``, free within ±gap/2 (a limited, lightly damped play).

    Both hinges move the same body, so the mass matrix is singular unless the play has a rotor
    inertia of its own: it gets the joint's armature, and at least 1 % of the DoF's inertia at
    ``qpos0`` (a joint without armature, e.g. the acrobot's shoulder, otherwise makes a twin that
    MuJoCo cannot step: its recordings diverge to 1e27 rad/s in the first steps).
    """
    j = index(model, "joint", joint)
    body = element(spec, "body", int(model.jnt_bodyid[j]))
    src = element(spec, "joint", j)
    dof = int(model.jnt_dofadr[j])
    inertia = float(dof_inertia(model, model.qpos0[None], 1)[dof])
    armature = max(float(model.dof_armature[dof]), 0.01 * inertia)
    body.add_joint(
        name=f"{src.name or f'joint{j}'}_backlash",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=list(src.axis),
        pos=list(src.pos),
        range=[-gap / 2, gap / 2],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        damping=0.01 * max(float(model.dof_damping[model.jnt_dofadr[j]]), 1e-3),
        armature=armature,
    )


@dataclasses.dataclass
class Twin:
    hidden: Hidden
    model: mujoco.MjModel
    keep_q: np.ndarray  # twin qpos indices of the nominal model's qpos, in order
    keep_v: np.ndarray


def build_twin(xml_path: str, nominal: mujoco.MjModel, hidden: Hidden, timestep: float) -> Twin:
    """Compile the twin of the nominal MJCF at ``xml_path`` with ``hidden`` applied."""
    spec = mujoco.MjSpec.from_file(str(xml_path))
    spec.option.timestep = timestep
    nominal = copy.copy(nominal)
    nominal.opt.timestep = timestep
    joints = [element(spec, "joint", j) for j in range(nominal.njnt)]  # the nominal joints, unnamed or not
    if hidden.kind == "backlash":
        add_backlash(spec, nominal, hidden.target, hidden.value)
    elif hidden.kind != "clean":
        apply_effect(spec, nominal, hidden.kind, hidden.target, hidden.value)
    m = spec.compile()
    keep_q, keep_v = [], []
    for jt in joints:
        j = int(jt.id)  # its id in the twin (a backlash hinge shifts those after it)
        nq = {0: 7, 1: 4}.get(int(m.jnt_type[j]), 1)
        nv = {0: 6, 1: 3}.get(int(m.jnt_type[j]), 1)
        keep_q += list(range(m.jnt_qposadr[j], m.jnt_qposadr[j] + nq))
        keep_v += list(range(m.jnt_dofadr[j], m.jnt_dofadr[j] + nv))
    return Twin(hidden, m, np.array(keep_q), np.array(keep_v))


def record(
    twin: Twin,
    controller: Controller,
    qpos0: np.ndarray,
    qvel0: np.ndarray,
    duration_s: float,
    rec_dt: float,
    rng: np.random.Generator,
    sigma_qpos: float = SIGMA_QPOS,
    sigma_qvel: float = SIGMA_QVEL,
    name: str = "rec",
    stop: Callable[[np.ndarray], bool] | None = None,
    preroll_s: float = 0.2,
) -> Recording:
    """One closed-loop recording of ``twin`` (nominal DoFs, noisy), controller at the recording rate.

    The controller runs ``preroll_s`` before the recording starts, as on a robot whose logging
    starts mid-operation (actuator histories and filters are then in use, not at rest).
    """
    m = twin.model
    d = mujoco.MjData(m)
    d.qpos[twin.keep_q] = qpos0
    d.qvel[twin.keep_v] = qvel0
    mujoco.mj_forward(m, d)
    k = int(round(rec_dt / m.opt.timestep))
    pre = int(round(preroll_s / rec_dt))
    n = int(round(duration_s / rec_dt)) + 1 + pre
    nom_q, nom_v = len(twin.keep_q), len(twin.keep_v)
    qs, vs, us = np.zeros((n, nom_q)), np.zeros((n, nom_v)), np.zeros((n, m.nu))
    end = n
    for i in range(n):
        q = d.qpos[twin.keep_q] + sigma_qpos * rng.standard_normal(nom_q)
        v = d.qvel[twin.keep_v] + sigma_qvel * rng.standard_normal(nom_v)
        u = np.asarray(controller(i * rec_dt, q, v), dtype=np.float64)
        qs[i], vs[i], us[i] = q, v, u
        if stop is not None and stop(d.qpos[twin.keep_q]):
            end = i + 1
            break
        d.ctrl[:] = u
        for _ in range(k):
            mujoco.mj_step(m, d)
        if not np.isfinite(d.qvel).all():
            end = i + 1
            break
    end = max(end, pre + 2)
    return Recording(name, np.arange(end - pre) * rec_dt, qs[pre:end], vs[pre:end], us[pre:end])


def pd_gait(model: mujoco.MjModel, seed: int) -> Controller:
    """Gait-like excitation for any model with joint actuators: PD tracking of phase-shifted sines.

    Each actuated hinge tracks ``c + A sin(2π f t + φ)`` plus a slower random sine, with a gait
    frequency f ∈ [0.8, 1.6] Hz shared by all joints and a half-cycle offset between the two
    halves of the actuator list (left/right legs); commands are clipped to the control range.
    """
    rng = np.random.default_rng(seed)
    acts = [a for a in range(model.nu) if model.actuator_trntype[a] == int(mujoco.mjtTrn.mjTRN_JOINT)]
    qadr = np.array([model.jnt_qposadr[model.actuator_trnid[a, 0]] for a in acts])
    vadr = np.array([model.jnt_dofadr[model.actuator_trnid[a, 0]] for a in acts])
    rng_lo = np.array([model.jnt_range[model.actuator_trnid[a, 0], 0] for a in acts])
    rng_hi = np.array([model.jnt_range[model.actuator_trnid[a, 0], 1] for a in acts])
    limited = np.array([model.jnt_limited[model.actuator_trnid[a, 0]] for a in acts]).astype(bool)
    center = np.where(limited, 0.5 * (rng_lo + rng_hi), 0.0)
    half = np.where(limited, 0.35 * (rng_hi - rng_lo) / 2, 0.5)
    f = rng.uniform(0.8, 1.6)
    f2 = rng.uniform(0.2, 0.5)
    phase = rng.uniform(0, 2 * np.pi, len(acts)) + np.pi * (np.arange(len(acts)) >= len(acts) // 2)
    phase2 = rng.uniform(0, 2 * np.pi, len(acts))
    amp = half * rng.uniform(0.5, 1.0, len(acts))
    umax = np.abs(model.actuator_ctrlrange[acts]).max(1)
    kp = umax / 0.3
    kd = 0.05 * kp
    lo, hi = model.actuator_ctrlrange[:, 0].copy(), model.actuator_ctrlrange[:, 1].copy()

    def control(t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        ref = center + amp * np.sin(2 * np.pi * f * t + phase) + 0.3 * amp * np.sin(2 * np.pi * f2 * t + phase2)
        u = np.zeros(model.nu)
        u[acts] = kp * (ref - q[qadr]) - kd * v[vadr]
        return np.clip(u, lo, hi)

    return control


def pilot_scales(model: mujoco.MjModel, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Per-DoF rms speed and mean inertia (mass-matrix diagonal) along a clean recording."""
    return np.sqrt(np.mean(rec.qvel**2, 0)) + 1e-3, dof_inertia(model, rec.qpos, 10)
