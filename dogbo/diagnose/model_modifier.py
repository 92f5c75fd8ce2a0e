"""Write physics terms into an MJCF through ``mujoco.MjSpec``: corrected models and "real" twins.

:func:`apply_effect` takes an effect in reported units (the ``value`` of ``diagnosis.json``) and
edits the spec, so that the compiled model is the nominal one with that effect; it is the inverse
of the reporting in :mod:`dogbo.diagnose.candidates` and is used both to write the corrected model
and to build the blind benchmark's twins (an independent path from the MjModel edits the fit uses).
"""

from __future__ import annotations

import mujoco
import numpy as np

from dogbo.diagnose.candidates import (
    KINDS,
    contact_pairs,
    ground_geoms,
    ground_pairs,
    ground_values,
    root_joint,
    touching,
)
from dogbo.diagnose.names import index


def _joint_targets(model: mujoco.MjModel, target: str) -> list[int]:
    """Joint ids of a joint term's target (a joint's name or label, or ``all`` non-root joints)."""
    if target != "all":
        j = index(model, "joint", target)
        if model.jnt_type[j] not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise ValueError(f"joint {target!r} is not a hinge or slide joint; joint terms act on one DoF")
        return [j]
    return [
        j
        for j in range(model.njnt)
        if not root_joint(model, j)
        and model.jnt_type[j] in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    ]


def _actuator_targets(model: mujoco.MjModel, target: str) -> list[int]:
    if target == "all":
        return list(range(model.nu))
    return [index(model, "actuator", target)]


def element(spec: mujoco.MjSpec, kind: str, i: int):
    """The spec element compiled as ``kind`` #``i`` (by its compiled id, not its name: it may have none)."""
    seq = {"joint": spec.joints, "body": spec.bodies, "geom": spec.geoms, "actuator": spec.actuators}[kind]
    if any(e.id < 0 for e in seq):
        spec.compile()  # assigns the ids
    for e in seq:
        if e.id == i:
            return e
    raise ValueError(f"the spec has no {kind} #{i}")


def apply_effect(spec: mujoco.MjSpec, model: mujoco.MjModel, kind: str, target: str, value: float) -> None:
    """Edit ``spec`` (compiled as ``model``) so ``kind`` on ``target`` has the reported ``value``.

    Joint terms set the joint's value (``all``: every non-root joint gets the same added amount
    ``value - mean nominal``); gain is a ratio on ``gear[0]``; a delay of d timesteps becomes
    ``delay = (d - 1/2) timestep`` with a zero-order-hold history of d + 2 samples (rounded up to
    exactly d steps by MuJoCo); lag (s) becomes ``dyntype="filterexact"``; mass
    scales mass and inertia of the body; ground terms scale the ground geom and its partners.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown effect kind {kind!r}; allowed: {', '.join(KINDS)}")
    h = float(model.opt.timestep)
    if kind in ("frictionloss", "damping", "damping_quadratic", "armature"):
        joints = _joint_targets(model, target)
        dofs = [int(model.jnt_dofadr[j]) for j in joints]
        field = {
            "frictionloss": model.dof_frictionloss,
            "damping": model.dof_damping,
            "damping_quadratic": model.dof_dampingpoly[:, 0],
            "armature": model.dof_armature,
        }[kind]
        added = value - float(np.mean(field[dofs]))
        for jid, d in zip(joints, dofs):
            j = element(spec, "joint", jid)
            new = float(field[d] + added)
            if kind == "frictionloss":
                j.frictionloss = new
            elif kind == "damping":
                j.damping[0] = new
            elif kind == "damping_quadratic":
                j.damping[1] = new
            else:
                j.armature = new
        return
    if kind.startswith("actuator_"):
        for a in _actuator_targets(model, target):
            act = element(spec, "actuator", a)
            if kind == "actuator_gain":
                act.gear[0] = float(model.actuator_gear[a, 0] * value)
            elif kind == "actuator_delay":
                # d steps, written as (d - 1/2) timesteps: MuJoCo's zero-order-hold history rounds
                # that up to d steps, robustly (d exactly would sit on a sample boundary)
                steps = int(round(value / h))
                act.delay = (steps - 0.5) * h if steps > 0 else 0.0
                act.nsample = steps + 2 if steps > 0 else 0
            else:
                act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
                act.dynprm[0] = float(value)
                act.actearly = 0
        return
    if kind == "mass":
        b = index(model, "body", target)
        ratio = value / float(model.body_mass[b])
        body = element(spec, "body", b)
        body.explicitinertial = True
        body.mass = float(value)
        body.ipos = model.body_ipos[b].copy()
        body.iquat = model.body_iquat[b].copy()
        body.inertia = model.body_inertia[b] * ratio
        body.fullinertia = np.full(6, np.nan)
        return
    if kind == "contact_offset":
        o = index(model, "geom", target)
        pairs = contact_pairs(model, o)
        for p in pairs:
            spec.pairs[p].margin = float(value)
        if not pairs:
            element(spec, "geom", o).margin = float(value)
        return
    # ground terms: the ground geom and every geom that can touch it, scaled alike
    g = index(model, "geom", target)
    if g not in ground_geoms(model):
        raise ValueError(f"geom {target!r} is not a ground geom (a world-body geom that collides)")
    tc, dr, mu = ground_values(model, g)
    nominal = {"ground_stiffness": tc, "ground_damping": dr, "ground_friction": mu}[kind]
    ratio = value / float(nominal)
    for p in ground_pairs(model, g):
        pair = spec.pairs[p]
        if kind == "ground_stiffness":
            pair.solref[0] = float(model.pair_solref[p, 0] * ratio)
        elif kind == "ground_damping":
            pair.solref[1] = float(model.pair_solref[p, 1] * ratio)
        else:
            pair.friction[0] = float(model.pair_friction[p, 0] * ratio)
            pair.friction[1] = float(model.pair_friction[p, 1] * ratio)
    for o in (g, *touching(model, g)):
        geom = element(spec, "geom", o)
        if kind == "ground_stiffness":
            geom.solref[0] = float(model.geom_solref[o, 0] * ratio)
            geom.solref[1] = float(model.geom_solref[o, 1])
        elif kind == "ground_damping":
            geom.solref[0] = float(model.geom_solref[o, 0])
            geom.solref[1] = float(model.geom_solref[o, 1] * ratio)
        else:
            geom.friction[0] = float(model.geom_friction[o, 0] * ratio)
