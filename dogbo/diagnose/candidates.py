"""The library of candidate physics terms, built automatically from a MuJoCo model.

Each :class:`Candidate` is one named MuJoCo knob (SPEC §8) with a scalar parameter ``theta``:

==================  ===========================  =====================  ===================
kind                target                       theta                  reported value
==================  ===========================  =====================  ===================
frictionloss        joint (or ``all`` joints)    added N m (N)          nominal + theta
damping             joint / ``all``              added N m s/rad        nominal + theta
damping_quadratic   joint / ``all``              added N m s²/rad²      nominal + theta
armature            joint / ``all``              added kg m²            nominal + theta
actuator_gain       actuator / ``all``           relative change        ratio 1 + theta
actuator_delay      actuator / ``all``           model steps            theta · timestep, s
actuator_lag        actuator / ``all``           τ, s                   τ, s
mass                body                         relative change        kg
ground_stiffness    ground geom                  relative change        solref timeconst, s
ground_damping      ground geom                  relative change        solref dampratio
ground_friction     ground geom                  relative change        sliding friction
contact_offset      geom touching the ground     added m                contact margin, m
==================  ===========================  =====================  ===================

``contact_offset`` is opt-in (``library(..., extra=("contact_offset",))``; reported as kind
``other`` with ``physics: contact_offset``): a geom meeting the ground earlier (+) or later (−)
than modelled — a sole or foot radius error, uneven ground, or a roll the model has no joint for.
It edits the ``margin`` of the explicit contact pairs between that geom and the ground (any sign),
or, for contacts by contype/conaffinity, the geom's own ``margin``, which MuJoCo mixes with the
ground's by taking the larger: then only offsets above the ground geom's margin take effect.

Joint terms exclude root joints: free joints, and the unactuated joints of a multi-joint floating
base (the first moving body below the world, possibly through static bodies, carrying two or more
joints none of which an actuator drives: the planar slide-slide-hinge base of a walker). A single
unactuated hinge on the world (a pendulum) is an ordinary joint: its friction is real physics.
Mass terms exclude bodies welded to the world, and bodies whose mass changes the dynamics exactly
as another's does (two bodies welded to each other at the same place in a planar model) are one
candidate, named for the first, with the others as its ``aliases``: no recording can tell them apart.
Ground terms scale the parameter on the ground geom *and* on every geom that can touch it, so the
contact's mixed value (MuJoCo takes the max of the frictions and the solmix average of solref)
scales by exactly the same factor.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import mujoco
import numpy as np

from dogbo.diagnose.names import label
from dogbo.diagnose.residual import Timing, dof_names

ADDITIVE = ("frictionloss", "damping", "damping_quadratic", "armature")
RELATIVE = ("actuator_gain", "mass", "ground_stiffness", "ground_damping", "ground_friction")
TIMING = ("actuator_delay", "actuator_lag")
OPTIONAL = ("contact_offset",)  # not in the default library (not benchmarked blind)
KINDS = ADDITIVE + RELATIVE + TIMING + OPTIONAL
MAX_OFFSET_M = 0.02  # contact offsets are searched within ±2 cm
# a secant, not a tangent: a contact that is millimetres away in the model is untouched by a tiny
# margin change, so the screening step is a typical offset (the refit then finds the value)
OFFSET_STEP_M = 2e-3
UNITS = {
    "frictionloss": "N m",
    "damping": "N m s/rad",
    "damping_quadratic": "N m s^2/rad^2",
    "armature": "kg m^2",
    "actuator_gain": "ratio",
    "actuator_delay": "s",
    "actuator_lag": "s",
    "mass": "kg",
    "ground_stiffness": "solref[0]: s (time constant), or -stiffness 1/s^2 if negative",
    "ground_damping": "solref[1]: damping ratio, or -damping 1/s if negative",
    "ground_friction": "sliding friction coefficient",
    "contact_offset": "m (contact margin; + = the geom meets the ground earlier)",
}
MAX_DELAY_STEPS = 60


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One physics term: ``kind`` on ``target`` (the element's :func:`~dogbo.diagnose.names.label`:
    its MuJoCo name, or e.g. ``actuator #2 (joint knee)`` if it has none; or ``all``).

    ``index``: model element ids it edits (dof ids, actuator ids, body ids, or the ground geoms
    followed by the geoms touching them); ``dofs``: the velocity DoFs it acts on directly
    (empty for bodies and ground); ``step``: finite-difference step of ``theta``.
    """

    kind: str
    target: str
    index: tuple[int, ...]
    dofs: tuple[int, ...]
    nominal: float
    step: float
    floor: float = -math.inf  # model-specific lower bound of theta (e.g. MuJoCo's 2-step solref limit)
    pairs: tuple[int, ...] = ()  # ground terms: explicit contact pairs edited (besides the geoms)
    aliases: tuple[str, ...] = ()  # mass terms: bodies with exactly the same effect on the dynamics

    @property
    def unit(self) -> str:
        return UNITS[self.kind]

    @property
    def group(self) -> bool:
        return self.target == "all"

    def value(self, theta: float, timestep: float) -> float:
        """The reported physical value for ``theta``."""
        if self.kind in ADDITIVE or self.kind == "contact_offset":
            return self.nominal + theta
        if self.kind == "actuator_delay":
            return theta * timestep
        if self.kind == "actuator_lag":
            return theta
        return self.nominal * (1.0 + theta)

    def lower(self) -> float:
        """Smallest admissible ``theta``."""
        if self.kind in ADDITIVE:
            return -self.nominal
        if self.kind == "contact_offset":
            return -MAX_OFFSET_M if self.pairs else max(-self.nominal, self.floor)
        if self.kind in TIMING:
            return 0.0
        return max(-0.9, self.floor)


def _actuated_dofs(model: mujoco.MjModel) -> set[int]:
    """DoFs driven by a joint-transmission actuator."""
    return {
        int(model.jnt_dofadr[model.actuator_trnid[a, 0]])
        for a in range(model.nu)
        if model.actuator_trntype[a] in (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
    }


def actuator_dofs(model: mujoco.MjModel, a: int) -> tuple[int, ...]:
    """The DoFs actuator ``a`` drives directly: its joint's, a fixed tendon's joints'; none (all) for
    spatial tendons, sites and bodies."""
    trn = int(model.actuator_trntype[a])
    tid = int(model.actuator_trnid[a, 0])
    if trn in (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)):
        if model.jnt_type[tid] in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
            return (int(model.jnt_dofadr[tid]),)
        return ()
    if trn == int(mujoco.mjtTrn.mjTRN_TENDON):
        adr, num = int(model.tendon_adr[tid]), int(model.tendon_num[tid])
        types = model.wrap_type[adr : adr + num]
        if num and all(t == int(mujoco.mjtWrap.mjWRAP_JOINT) for t in types):
            return tuple(sorted({int(model.jnt_dofadr[model.wrap_objid[w]]) for w in range(adr, adr + num)}))
    return ()


def root_joint(model: mujoco.MjModel, j: int) -> bool:
    """Whether joint ``j`` is (part of) the floating base: see the module docstring."""
    if model.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_FREE):
        return True
    b = int(model.jnt_bodyid[j])
    if model.body_weldid[model.body_parentid[b]] != 0 or model.body_jntnum[b] < 2:
        return False
    first = int(model.body_jntadr[b])
    dofs = {int(model.jnt_dofadr[k]) for k in range(first, first + int(model.body_jntnum[b]))}
    return not dofs & _actuated_dofs(model)


def mass_aliases(
    model: mujoco.MjModel, bodies: list[int], qpos: np.ndarray, qvel: np.ndarray, nrows: int = 8
) -> list[list[int]]:
    """``bodies`` grouped into classes whose mass (scaled with inertia) changes the dynamics identically.

    Compares the derivatives of the mass matrix and the bias forces (gravity, Coriolis) at ``nrows``
    recorded states: two bodies are aliases when these are exactly proportional (cosine > 1 − 1e-9)
    and they belong to the same rigid (welded) group.
    """
    d = mujoco.MjData(model)
    full = np.zeros((model.nv, model.nv))
    rows = np.linspace(0, len(qpos) - 1, min(nrows, len(qpos))).astype(int)

    def signature(m: mujoco.MjModel) -> np.ndarray:
        out = []
        for r in rows:
            d.qpos[:], d.qvel[:] = qpos[r], qvel[r]
            mujoco.mj_forward(m, d)
            mujoco.mj_fullM(m, d, full)
            out += [full.ravel().copy(), d.qfrc_bias.copy()]
        return np.concatenate(out)

    base = signature(model)
    sig = {}
    for b in bodies:
        m = copy.copy(model)
        m.body_mass[b] *= 1.01
        m.body_inertia[b] *= 1.01
        v = signature(m) - base
        n = np.linalg.norm(v)
        sig[b] = v / n if n > 0 else v
    classes: list[list[int]] = []
    for b in bodies:
        for cl in classes:
            a = cl[0]
            if model.body_weldid[a] == model.body_weldid[b] and abs(float(sig[a] @ sig[b])) > 1.0 - 1e-9:
                cl.append(b)
                break
        else:
            classes.append([b])
    return classes


def dof_inertia(model: mujoco.MjModel, qpos: np.ndarray, nrows: int) -> np.ndarray:
    """Mean diagonal of the mass matrix (kg m² or kg per DoF) over ``nrows`` states spread over ``qpos``."""
    d = mujoco.MjData(model)
    full = np.zeros((model.nv, model.nv))
    inertia = np.zeros(model.nv)
    rows = np.linspace(0, len(qpos) - 1, min(nrows, len(qpos))).astype(int)
    for r in rows:
        d.qpos[:] = qpos[r]
        mujoco.mj_forward(model, d)
        mujoco.mj_fullM(model, d, full)
        inertia += np.diag(full) / len(rows)
    return inertia


def _dof_scales(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, dt: float):
    """Per-DoF inertia (kg m²), rms speed and rms acceleration of the recordings."""
    inertia = dof_inertia(model, qpos, 20)
    vrms = np.sqrt(np.mean(qvel**2, axis=0)) + 1e-6
    arms = np.sqrt(np.mean((np.diff(qvel, axis=0) / dt) ** 2, axis=0)) + 1e-6
    return inertia, vrms, arms


def ground_geoms(model: mujoco.MjModel) -> list[int]:
    """World-body geoms that collide with something (by contype/conaffinity or an explicit pair)."""
    paired = set(ground_pairs(model, None))
    return [
        int(g)
        for g in np.flatnonzero(model.geom_bodyid == 0)
        if model.geom_contype[g] or model.geom_conaffinity[g] or g in paired
    ]


def ground_pairs(model: mujoco.MjModel, g: int | None) -> list[int]:
    """Explicit contact pairs with world geom ``g`` (``None``: the world geoms of all such pairs)."""
    out = []
    for p in range(model.npair):
        g1, g2 = int(model.pair_geom1[p]), int(model.pair_geom2[p])
        for a in (g1, g2):
            if model.geom_bodyid[a] == 0 and (g is None or a == g):
                out.append(p if g is not None else a)
    return out


def ground_values(model: mujoco.MjModel, g: int) -> tuple[float, float, float]:
    """(solref timeconst, dampratio, sliding friction) of contacts with ground geom ``g``."""
    pairs = ground_pairs(model, g)
    if pairs:
        p = pairs[0]
        return float(model.pair_solref[p, 0]), float(model.pair_solref[p, 1]), float(model.pair_friction[p, 0])
    return float(model.geom_solref[g, 0]), float(model.geom_solref[g, 1]), float(model.geom_friction[g, 0])


def touching(model: mujoco.MjModel, g: int) -> list[int]:
    out = []
    for o in range(model.ngeom):
        if model.geom_bodyid[o] == 0:
            continue
        if (model.geom_contype[g] & model.geom_conaffinity[o]) or (model.geom_contype[o] & model.geom_conaffinity[g]):
            out.append(o)
    return out


def contact_pairs(model: mujoco.MjModel, o: int) -> list[int]:
    """Explicit contact pairs between geom ``o`` and a world geom."""
    out = []
    for p in range(model.npair):
        g1, g2 = int(model.pair_geom1[p]), int(model.pair_geom2[p])
        if o in (g1, g2) and model.geom_bodyid[g2 if g1 == o else g1] == 0:
            out.append(p)
    return out


def library(
    model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, dt: float, extra: tuple[str, ...] = ()
) -> list[Candidate]:
    """All candidate terms of ``model``; steps scaled from the recordings (``qpos``, ``qvel``).

    ``extra``: opt-in kinds of :data:`OPTIONAL` to add.
    """
    unknown = [k for k in extra if k not in OPTIONAL]
    if unknown:
        raise ValueError(f"unknown extra candidate kinds {unknown}; allowed: {', '.join(OPTIONAL)}")
    names = dof_names(model)
    inertia, vrms, arms = _dof_scales(model, qpos, qvel, dt)
    force = inertia * arms  # typical generalised force per DoF
    cands: list[Candidate] = []
    joint_dofs = []
    for j in range(model.njnt):
        if root_joint(model, j) or model.jnt_type[j] not in (
            int(mujoco.mjtJoint.mjJNT_HINGE),
            int(mujoco.mjtJoint.mjJNT_SLIDE),
        ):
            continue
        dof = int(model.jnt_dofadr[j])
        joint_dofs.append(dof)
        jname = names[dof]
        for kind, nominal, step in (
            ("frictionloss", model.dof_frictionloss[dof], 0.02 * force[dof]),
            ("damping", model.dof_damping[dof], 0.02 * force[dof] / vrms[dof]),
            ("damping_quadratic", model.dof_dampingpoly[dof, 0], 0.02 * force[dof] / vrms[dof] ** 2),
            ("armature", model.dof_armature[dof], 0.02 * inertia[dof]),
        ):
            cands.append(Candidate(kind, jname, (dof,), (dof,), float(nominal), float(step)))
    if len(joint_dofs) > 1:
        per = {}
        for c in cands:
            per.setdefault(c.kind, []).append(c)
        for kind, group in per.items():
            nominal = float(np.mean([c.nominal for c in group]))
            step = float(np.median([c.step for c in group]))
            idx = tuple(i for c in group for i in c.index)
            cands.append(Candidate(kind, "all", idx, idx, nominal, step))
    acts = []
    for a in range(model.nu):
        aname = label(model, "actuator", a)
        dofs = actuator_dofs(model, a)
        acts.append((a, aname, dofs))
        cands.append(Candidate("actuator_gain", aname, (a,), dofs, 1.0, 0.02))
        cands.append(Candidate("actuator_delay", aname, (a,), dofs, 0.0, 1.0))
        cands.append(Candidate("actuator_lag", aname, (a,), dofs, 0.0, float(model.opt.timestep)))
    if model.nu > 1:
        idx = tuple(a for a, _, _ in acts)
        dofs = tuple(d for _, _, ds in acts for d in ds)
        cands.append(Candidate("actuator_gain", "all", idx, dofs, 1.0, 0.02))
        cands.append(Candidate("actuator_delay", "all", idx, dofs, 0.0, 1.0))
        cands.append(Candidate("actuator_lag", "all", idx, dofs, 0.0, float(model.opt.timestep)))

    def bname(b: int) -> str:
        return label(model, "body", b)

    moving = [b for b in range(1, model.nbody) if model.body_mass[b] > 0 and model.body_weldid[b] != 0]
    for cl in mass_aliases(model, moving, qpos, qvel):
        b = cl[0]
        cands.append(
            Candidate(
                "mass", bname(b), (b,), (), float(model.body_mass[b]), 0.02, aliases=tuple(bname(o) for o in cl[1:])
            )
        )
    for g in ground_geoms(model):
        gname = label(model, "geom", g)
        idx = (g, *touching(model, g))
        pairs = tuple(ground_pairs(model, g))
        tc, dr, mu = ground_values(model, g)
        # MuJoCo clamps the time constant at two timesteps (refsafe)
        cands.append(
            Candidate(
                "ground_stiffness",
                gname,
                idx,
                (),
                tc,
                0.05,
                floor=2.0 * float(model.opt.timestep) / tc - 1.0 if tc > 0 else -0.9,
                pairs=pairs,
            )
        )
        cands.append(Candidate("ground_damping", gname, idx, (), dr, 0.05, pairs=pairs))
        cands.append(Candidate("ground_friction", gname, idx, (), mu, 0.05, pairs=pairs))
    if "contact_offset" in extra:
        seen: set[int] = set()
        for g in ground_geoms(model):
            others = [
                int(model.pair_geom2[p] if model.pair_geom1[p] == g else model.pair_geom1[p])
                for p in ground_pairs(model, g)
            ] + touching(model, g)
            for o in others:
                if o in seen:
                    continue
                seen.add(o)
                pairs = tuple(contact_pairs(model, o))
                nominal = float(model.pair_margin[pairs[0]] if pairs else model.geom_margin[o])
                floor = -math.inf if pairs else float(model.geom_margin[g]) - nominal
                cands.append(
                    Candidate(
                        "contact_offset",
                        label(model, "geom", o),
                        (o,),
                        (),
                        nominal,
                        OFFSET_STEP_M,
                        floor=floor,
                        pairs=pairs,
                    )
                )
    return cands


def apply(nominal: mujoco.MjModel, terms: list[tuple[Candidate, float]]) -> tuple[mujoco.MjModel, Timing]:
    """A copy of ``nominal`` with every ``(candidate, theta)`` applied, and the actuator timing."""
    m = copy.copy(nominal)
    timing = Timing.none(m.nu)
    for c, theta in terms:
        idx = list(c.index)
        if c.kind == "frictionloss":
            m.dof_frictionloss[idx] = nominal.dof_frictionloss[idx] + theta
        elif c.kind == "damping":
            m.dof_damping[idx] = nominal.dof_damping[idx] + theta
        elif c.kind == "damping_quadratic":
            m.dof_dampingpoly[idx, 0] = nominal.dof_dampingpoly[idx, 0] + theta
        elif c.kind == "armature":
            m.dof_armature[idx] = nominal.dof_armature[idx] + theta
        elif c.kind == "actuator_gain":
            m.actuator_gear[idx, 0] = nominal.actuator_gear[idx, 0] * (1.0 + theta)
        elif c.kind == "actuator_delay":
            timing.delay_steps[idx] = int(round(theta))
        elif c.kind == "actuator_lag":
            timing.lag_s[idx] = max(float(theta), 0.0)
        elif c.kind == "mass":
            m.body_mass[idx] = nominal.body_mass[idx] * (1.0 + theta)
            m.body_inertia[idx] = nominal.body_inertia[idx] * (1.0 + theta)
        elif c.kind == "ground_stiffness":
            m.geom_solref[idx, 0] = nominal.geom_solref[idx, 0] * (1.0 + theta)
            m.pair_solref[list(c.pairs), 0] = nominal.pair_solref[list(c.pairs), 0] * (1.0 + theta)
        elif c.kind == "ground_damping":
            m.geom_solref[idx, 1] = nominal.geom_solref[idx, 1] * (1.0 + theta)
            m.pair_solref[list(c.pairs), 1] = nominal.pair_solref[list(c.pairs), 1] * (1.0 + theta)
        elif c.kind == "ground_friction":
            m.geom_friction[idx, 0] = nominal.geom_friction[idx, 0] * (1.0 + theta)
            m.pair_friction[list(c.pairs), :2] = nominal.pair_friction[list(c.pairs), :2] * (1.0 + theta)
        elif c.kind == "contact_offset":
            if c.pairs:
                m.pair_margin[list(c.pairs)] = nominal.pair_margin[list(c.pairs)] + theta
            else:
                m.geom_margin[idx] = nominal.geom_margin[idx] + theta
        else:  # pragma: no cover - the library only makes the kinds above
            raise ValueError(f"unknown candidate kind {c.kind!r}")
    return m, timing
