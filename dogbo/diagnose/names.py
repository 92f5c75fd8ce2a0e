"""Readable, resolvable names of model elements, named or not.

Any element of someone's MJCF may be unnamed: root joints, bodies, geoms, actuators. Every element
the diagnosis reports is labelled by :func:`label` — its MJCF ``name`` if it has one, otherwise its
type and index with what identifies it, e.g. ``actuator #2 (joint thigh_joint)``, ``body #3 (joint
right_knee)``, ``geom #0 (body world)`` — and :func:`index` turns a label (or a name) back into the
element's index, so corrected models and twins are edited by index, never by a name that does not
exist.
"""

from __future__ import annotations

import re

import mujoco

OBJ = {
    "joint": mujoco.mjtObj.mjOBJ_JOINT,
    "body": mujoco.mjtObj.mjOBJ_BODY,
    "geom": mujoco.mjtObj.mjOBJ_GEOM,
    "actuator": mujoco.mjtObj.mjOBJ_ACTUATOR,
    "tendon": mujoco.mjtObj.mjOBJ_TENDON,
    "site": mujoco.mjtObj.mjOBJ_SITE,
}
_COUNT = {"joint": "njnt", "body": "nbody", "geom": "ngeom", "actuator": "nu", "tendon": "ntendon", "site": "nsite"}
_TRN = {
    int(mujoco.mjtTrn.mjTRN_JOINT): "joint",
    int(mujoco.mjtTrn.mjTRN_JOINTINPARENT): "joint",
    int(mujoco.mjtTrn.mjTRN_TENDON): "tendon",
    int(mujoco.mjtTrn.mjTRN_SITE): "site",
    int(mujoco.mjtTrn.mjTRN_BODY): "body",
    int(mujoco.mjtTrn.mjTRN_SLIDERCRANK): "site",
}
_JOINT_TYPE = {
    int(mujoco.mjtJoint.mjJNT_FREE): "free",
    int(mujoco.mjtJoint.mjJNT_BALL): "ball",
    int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
    int(mujoco.mjtJoint.mjJNT_HINGE): "hinge",
}


def name_of(model: mujoco.MjModel, kind: str, i: int) -> str:
    """The element's MJCF name ('' if it has none)."""
    return mujoco.mj_id2name(model, OBJ[kind], int(i)) or ""


def label(model: mujoco.MjModel, kind: str, i: int) -> str:
    """The element's name, or ``"<kind> #<index> (<what identifies it>)"`` for an unnamed one."""
    i = int(i)
    name = name_of(model, kind, i)
    if name:
        return name
    return f"{kind} #{i}{_context(model, kind, i)}"


def _context(model: mujoco.MjModel, kind: str, i: int) -> str:
    if kind == "actuator":
        what = _TRN.get(int(model.actuator_trntype[i]), "")
        tid = int(model.actuator_trnid[i, 0])
        return f" ({what} {label(model, what, tid)})" if what and tid >= 0 else ""
    if kind == "joint":
        return f" ({_JOINT_TYPE[int(model.jnt_type[i])]} of {label(model, 'body', int(model.jnt_bodyid[i]))})"
    if kind == "body":
        first, n = int(model.body_jntadr[i]), int(model.body_jntnum[i])
        named = [name_of(model, "joint", j) for j in range(first, first + n) if name_of(model, "joint", j)]
        if named:
            return f" (joint {named[0]})"
        return f" (child of {label(model, 'body', int(model.body_parentid[i]))})" if i > 0 else ""
    if kind in ("geom", "site"):
        bid = int(model.geom_bodyid[i] if kind == "geom" else model.site_bodyid[i])
        return f" (on {label(model, 'body', bid)})"
    return ""


def index(model: mujoco.MjModel, kind: str, target: str) -> int:
    """The index of the ``kind`` element named or labelled ``target``; a clear error if there is none.

    Accepts a name, a :func:`label` (``"<kind> #<i> ..."``), and the older ``geom:<i>`` form.
    """
    i = mujoco.mj_name2id(model, OBJ[kind], target)
    if i >= 0:
        return int(i)
    match = re.match(rf"^{kind}\s*#(\d+)(\s|$)", target)
    if match is None and kind == "geom":
        match = re.match(r"^geom:(\d+)$", target)
    n = int(getattr(model, _COUNT[kind]))
    if match and int(match.group(1)) < n:
        i = int(match.group(1))
        if target == label(model, kind, i) or not target[match.end() :].strip() or target.startswith("geom:"):
            return i
    raise ValueError(
        f"no {kind} named {target!r} in the model (give its name, or '{kind} #<index>' for an "
        f"unnamed one; the model has {n} {kind}(s))"
    )
