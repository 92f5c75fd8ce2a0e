"""Write physics terms into an MJCF through ``mujoco.MjSpec``: corrected models and "real" twins.

:func:`apply_effect` takes an effect in reported units (the ``value`` of ``diagnosis.json``) and
edits the spec, so that the compiled model is the nominal one with that effect; it is the inverse
of the reporting in :mod:`dogbo.diagnose.candidates` and is used both to write the corrected model
and to build the blind benchmark's twins (an independent path from the MjModel edits the fit uses).
"""

from __future__ import annotations

import mujoco
import numpy as np

from dogbo.diagnose.candidates import (KINDS, root_joint, touching, contact_pairs, ground_geoms, ground_pairs,
                                       ground_values)


def _joint_targets(model: mujoco.MjModel, target: str) -> list[str]:
    if target != "all":
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, target) < 0:
            raise ValueError(f"no joint named {target!r} in the model")
        return [target]
    return [model.joint(j).name for j in range(model.njnt)
            if not root_joint(model, j) and model.jnt_type[j] in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))]


def _actuator_targets(model: mujoco.MjModel, target: str) -> list[int]:
    if target == "all":
        return list(range(model.nu))
    a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, target)
    if a < 0:
        raise ValueError(f"no actuator named {target!r} in the model")
    return [a]


def _geom_id(model: mujoco.MjModel, target: str) -> int:
    if target.startswith("geom:"):
        return int(target.split(":", 1)[1])
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, target)
    if g < 0:
        raise ValueError(f"no geom named {target!r} in the model")
    return g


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
        names = _joint_targets(model, target)
        dofs = [int(model.jnt_dofadr[model.joint(n).id]) for n in names]
        field = {"frictionloss": model.dof_frictionloss, "damping": model.dof_damping,
                 "damping_quadratic": model.dof_dampingpoly[:, 0], "armature": model.dof_armature}[kind]
        added = value - float(np.mean(field[dofs]))
        for n, d in zip(names, dofs):
            j = spec.joint(n)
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
            act = spec.actuators[a]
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
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, target)
        if b < 0:
            raise ValueError(f"no body named {target!r} in the model")
        ratio = value / float(model.body_mass[b])
        body = spec.body(target)
        body.explicitinertial = True
        body.mass = float(value)
        body.ipos = model.body_ipos[b].copy()
        body.iquat = model.body_iquat[b].copy()
        body.inertia = model.body_inertia[b] * ratio
        body.fullinertia = np.full(6, np.nan)
        return
    if kind == "contact_offset":
        o = _geom_id(model, target)
        pairs = contact_pairs(model, o)
        for p in pairs:
            spec.pairs[p].margin = float(value)
        if not pairs:
            spec.geoms[o].margin = float(value)
        return
    # ground terms: the ground geom and every geom that can touch it, scaled alike
    g = _geom_id(model, target)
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
        geom = spec.geoms[o]
        if kind == "ground_stiffness":
            geom.solref[0] = float(model.geom_solref[o, 0] * ratio)
            geom.solref[1] = float(model.geom_solref[o, 1])
        elif kind == "ground_damping":
            geom.solref[0] = float(model.geom_solref[o, 0])
            geom.solref[1] = float(model.geom_solref[o, 1] * ratio)
        else:
            geom.friction[0] = float(model.geom_friction[o, 0] * ratio)
