"""The blind benchmark: twins with hidden effects, diagnosed without being told, and scored.

Subjects are models with an excitation: the dogbo biped (``no_boom`` level, walking under the 5-D
reactive controller) and dm_control's planar walker, loaded at run time from the installed
``dm_control`` package (its MJCF only; PD-tracked gait-like sines). Each twin gets three training
recordings and one held-out recording; the diagnosis sees the nominal MJCF and the files only.
Results are appended one JSON line per twin, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

from dogbo.diagnose import twins
from dogbo.diagnose.pipeline import diagnose_recordings
from dogbo.diagnose.residual import matched_model
from dogbo.sim.controllers import registry
from dogbo.sim.robot import build_robot, build_spec
from dogbo.sim.start import initial_state

REC_DT = 0.002  # 500 Hz recordings
#: the widened benchmark's class cycles (fixed before it ran): hidden classes cycled by seed, so 33
#: consecutive seeds give every library class 3 twins, 6 clean twins and 3 backlash twins; models
#: without a ground (the acrobot) cycle the joint, mass and gain classes (24 seeds: 3, 6 and 3)
GROUND_CYCLE = (
    "frictionloss",
    "damping",
    "armature",
    "mass",
    "actuator_gain",
    "ground_stiffness",
    "ground_damping",
    "ground_friction",
    "clean",
    "clean",
    "backlash",
)
NO_GROUND_CYCLE = ("frictionloss", "damping", "armature", "mass", "actuator_gain", "clean", "clean", "backlash")
#: development seeds of the widened benchmark (6000 + 3 cycles)
DEV_FIRST_SEED = 6000
#: the untouched split, fixed before it ran: one cycle per model, hopper 11700-11710 and
#: cheetah_anon 11800-11810 (GROUND_CYCLE), acrobot 11900-11907 (NO_GROUND_CYCLE), each run once
#: with --budget-s 60 and the final code. Earlier untouched splits were read after their runs and
#: are development rows now: 11400-11410 / 11500-11510 / 11600-11607 (``DEV9_FIRST_SEED``; its
#: cheetah ground stiffness 11500, named ground damping beside a compensating stiffness, gave the
#: survivors' refit after the held-out need), 11100-11110 / 11200-11210 / 11300-11307 (``DEV8_FIRST_SEED``; its clean
#: hopper 11107, unexplained at the waist, gave the held-out replication of ``pipeline.FLOOR_Z``),
#: 10800-10810 / 10900-10910 / 11000-11007 (``DEV7_FIRST_SEED``; its cheetah backlash 10900 ended at
#: 63 s and gave the refit's price per native fit), 10500-10510 / 10600-10610 / 10700-10707
#: (``DEV6_FIRST_SEED``; its cheetah ground damping 10610 was read for the contact-softness misses
#: that gave the window test's nested start), 10200-10210 / 10300-10310 / 10400-10407
#: (``DEV5_FIRST_SEED``; its clean cheetah 10304 gave the floor-level margin of
#: ``pipeline.FLOOR_Z``), 9900-9910 / 10000-10010 / 10100-10107 (``DEV4_FIRST_SEED``; its misses
#: gave no rule), 9600-9610 / 9700-9710 / 9800-9807 (``DEV3_FIRST_SEED``; acrobot 9801 gave the
#: window test's group-member rule), 9300-9310 / 9400-9410 / 9500-9507 (``DEV2_FIRST_SEED``; their
#: misses gave the group-term parsimony, the floor recalibrated at ground terms and the verdict for
#: weak terms), and before them 9000-9009 and 9100-9110 (hopper 9001's trace gave
#: ``fit.structure_left``).
DEV2_FIRST_SEED = {"hopper": 9300, "cheetah_anon": 9400, "acrobot": 9500}
DEV3_FIRST_SEED = {"hopper": 9600, "cheetah_anon": 9700, "acrobot": 9800}
DEV4_FIRST_SEED = {"hopper": 9900, "cheetah_anon": 10000, "acrobot": 10100}
DEV5_FIRST_SEED = {"hopper": 10200, "cheetah_anon": 10300, "acrobot": 10400}
DEV6_FIRST_SEED = {"hopper": 10500, "cheetah_anon": 10600, "acrobot": 10700}
DEV7_FIRST_SEED = {"hopper": 10800, "cheetah_anon": 10900, "acrobot": 11000}
DEV8_FIRST_SEED = {"hopper": 11100, "cheetah_anon": 11200, "acrobot": 11300}
DEV9_FIRST_SEED = {"hopper": 11400, "cheetah_anon": 11500, "acrobot": 11600}
UNTOUCHED_FIRST_SEED = {"hopper": 11700, "cheetah_anon": 11800, "acrobot": 11900}


@dataclasses.dataclass
class Subject:
    """A model to benchmark on: MJCF path, excitation and start state."""

    name: str
    xml: Path
    controller: Callable[[mujoco.MjModel, int], twins.Controller]  # (nominal, seed) -> controller
    start: Callable[[mujoco.MjModel, int], tuple[np.ndarray, np.ndarray]]
    stop: Callable[[np.ndarray], bool] | None = None
    duration_s: float = 6.0


#: dm_control suite models the benchmark takes as they ship (PD-tracked multisines on every joint motor)
SUITE = ("walker", "hopper", "cheetah", "acrobot", "finger")
#: suite models with their names stripped, as public MJCF often is: the source model of each
ANONYMOUS = {"cheetah_anon": "cheetah"}
SUBJECTS = SUITE + tuple(ANONYMOUS)


def anonymous_xml(source: str | os.PathLike) -> str:
    """The MJCF at ``source`` with every name the MJCF does not need removed.

    Actuators, geoms (the ground too), bodies and the joints no actuator names lose their names;
    the actuated joints keep theirs (an MJCF actuator names its joint), default classes, materials,
    cameras and lights stay; sensors, which name the elements they read, are dropped. The
    diagnosis then has to address the elements by type and index (``actuator #2 (joint bfoot)``)."""
    spec = mujoco.MjSpec.from_file(str(source))
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    actuated = {a.target for a in spec.actuators}
    for a in spec.actuators:
        a.name = ""
    for g in spec.geoms:
        g.name = ""
    for b in spec.bodies:
        if b.name != "world":
            b.name = ""
    for j in spec.joints:
        if j.name not in actuated:
            j.name = ""
    spec.compile()
    return spec.to_xml()


def _suite_xml(name: str) -> Path:
    spec = importlib.util.find_spec("dm_control")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(f"the {name} subject needs dm_control installed (pip install dm_control)")
    return Path(spec.submodule_search_locations[0]) / "suite" / f"{name}.xml"


def suite_subject(name: str) -> Subject:
    """A dm_control suite model (:data:`SUBJECTS`), from the installed package (``pip install dm_control``).

    Only its MJCF is used: ``walker`` (planar biped), ``hopper`` (planar one-legged, default class
    damping 0.05 and armature 0.2), ``cheetah`` (planar, per-joint default classes with damping 1.5-6
    and springs of stiffness 60-240, 10 ms timestep), ``acrobot`` (a two-link pendulum, one motor at
    the elbow, no ground), ``finger`` (a two-joint finger, damping 2.5, turning a free hinge);
    ``cheetah_anon``: the cheetah with its names stripped (:func:`anonymous_xml`), built from the
    installed XML and written to the temporary directory (rewritten only when its content changes)."""
    if name not in SUBJECTS:
        raise ValueError(f"unknown suite subject {name!r}; choose from {', '.join(SUBJECTS)}")
    if name in ANONYMOUS:
        text = anonymous_xml(_suite_xml(ANONYMOUS[name]))
        xml = Path(tempfile.gettempdir()) / "dogbo-diagnose-models" / f"{name}.xml"
        xml.parent.mkdir(parents=True, exist_ok=True)
        if not xml.exists() or xml.read_text() != text:
            tmp = xml.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(text)
            os.replace(tmp, xml)
    else:
        xml = _suite_xml(name)

    def start(model: mujoco.MjModel, seed: int):
        return model.qpos0.copy(), np.zeros(model.nv)

    return Subject(name, xml, twins.pd_gait, start)


def walker_subject() -> Subject:
    """dm_control's planar walker, from the installed package (``pip install dm_control``)."""
    return suite_subject("walker")


def simulator_xml(level: str) -> str:
    """The MJCF of a biped level as a nominal simulator for the diagnosis: without the actuators'
    history buffers (the diagnosis takes none; a command delay is one of the effects it finds)."""
    spec = build_spec(level)
    for act in spec.actuators:
        act.delay = 0.0
        act.nsample = 0
    return spec.to_xml()


def biped_subject(workdir: str | os.PathLike) -> Subject:
    """The dogbo biped without boom, written as an MJCF, walking under the reactive controller."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    xml = workdir / "biped_no_boom.xml"
    if not xml.exists():
        tmp = xml.with_suffix(".tmp")
        tmp.write_text(simulator_xml("no_boom"))
        os.replace(tmp, xml)
    robot = build_robot("no_boom")
    space = registry.space("5d")

    def controller(model: mujoco.MjModel, seed: int) -> twins.Controller:
        rng = np.random.default_rng(seed)
        x = space.nominal_free() * rng.uniform(0.9, 1.1, space.dim)
        lo, hi = space.bounds
        x = np.clip(x, lo, hi)
        ctl_model = copy.copy(robot.model)
        ctl_model.opt.timestep = REC_DT  # the controller runs at the recording rate
        ctl = registry.make("5d", dataclasses.replace(robot, model=ctl_model), x[None])

        def control(t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
            return ctl.control(robot.planar(q[None], v[None]))[0]

        return control

    def start(model: mujoco.MjModel, seed: int):
        return initial_state(robot)

    pitch, z = int(robot.root[2]), int(robot.root[1])

    def stop(q: np.ndarray) -> bool:  # fallen: hip below 0.55 m or torso pitched over
        return bool(q[z] + 0.93 < 0.55 or abs(q[pitch]) > 0.8)

    return Subject("biped", xml, controller, start, stop)


def make_twin(
    subject: Subject,
    nominal: mujoco.MjModel,
    seed: int,
    scales,
    classes: tuple[str, ...] = twins.CLASSES,
    stratified: bool = False,
) -> tuple[twins.Twin, list]:
    """The twin of ``seed`` and its four recordings (three training, one held-out)."""
    m, _, _ = matched_model(nominal, REC_DT)
    hidden = twins.draw_hidden(m, seed, *scales, classes=classes, stratified=stratified)
    twin = twins.build_twin(str(subject.xml), nominal, hidden, float(m.opt.timestep))
    rng = np.random.default_rng(10_000 + seed)
    recs = []
    for i in range(4):
        q0, v0 = subject.start(nominal, 100 * seed + i)
        recs.append(
            twins.record(
                twin,
                subject.controller(nominal, 100 * seed + i),
                q0,
                v0,
                subject.duration_s,
                REC_DT,
                rng,
                name=f"twin{seed}_rec{i}",
                stop=subject.stop,
            )
        )
    return twin, recs


def pilot(subject: Subject, nominal: mujoco.MjModel):
    """Per-DoF scales (rms speed, inertia) of a clean recording: what effect sizes are scaled by."""
    m, _, _ = matched_model(nominal, REC_DT)
    clean = twins.build_twin(str(subject.xml), nominal, twins.Hidden("clean"), float(m.opt.timestep))
    q0, v0 = subject.start(nominal, 0)
    rec = twins.record(
        clean,
        subject.controller(nominal, 0),
        q0,
        v0,
        subject.duration_s,
        REC_DT,
        np.random.default_rng(0),
        stop=subject.stop,
    )
    return twins.pilot_scales(m, rec)


def run(
    subject: Subject,
    n: int,
    out: str | os.PathLike,
    first_seed: int = 0,
    nthread: int = 2,
    progress: Callable[[str], None] | None = None,
    classes: tuple[str, ...] = twins.CLASSES,
    stratified: bool = False,
    refit: str = "one_step",
    window_test: bool = True,
    budget_s: float | None = None,
) -> list[dict]:
    """Diagnose ``n`` twins of ``subject`` (seeds ``first_seed…``), appending to ``out`` (JSONL).

    ``classes``: the hidden-effect classes drawn from (``("clean",)`` measures false alarms);
    ``stratified``: cycle through them by seed instead of drawing the class; ``refit``: the
    diagnosis' final fit (``one_step`` or ``multistep``); ``window_test``: its window test;
    ``budget_s``: its budget (seconds per diagnosis).
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = {r["seed"]: r for r in load(out)} if out.exists() else {}
    nominal = mujoco.MjModel.from_xml_path(str(subject.xml))
    scales = pilot(subject, nominal)
    for seed in range(first_seed, first_seed + n):
        if seed in done:
            continue
        t0 = time.perf_counter()
        twin, recs = make_twin(subject, nominal, seed, scales, classes, stratified)
        sim_s = time.perf_counter() - t0
        hidden = twin.hidden
        oracle = None if hidden.kind == "backlash" else ([] if hidden.kind == "clean" else [hidden.as_dict()])
        dg, _ = diagnose_recordings(
            subject.xml,
            recs[:3],
            recs[3:],
            nthread=nthread,
            oracle=oracle,
            refit=refit,
            window_test=window_test,
            budget_s=budget_s,
        )
        row = {
            "subject": subject.name,
            "seed": seed,
            "hidden": hidden.as_dict(),
            "verdict": dg["verdict"],
            "effects": dg["effects"],
            "unexplained": dg["unexplained"],
            "located": [c for c in dg["located"] if c["significant"]],
            "fit": dg["fit"],
            "noise": dg["noise"],
            "trace": dg["selection"]["trace"],
            "weak_terms": dg["weak_terms"],
            "worst_dof": dg["selection"]["worst_dof"],
            "survivors_refit": dg["selection"]["survivors_refit"],
            "completeness": {
                "value": dg["selection"]["completeness"],
                "train_nrmse": dg["selection"]["train_nrmse_after_all_terms"],
                **dg["selection"]["completeness_detail"],
            },
            "samples": int(sum(len(r) for r in recs[:3])),
            "seconds": dg["seconds"],
            "simulate_s": sim_s,
            "multistep": dg["multistep"],
            "budget": dg["budget"],
        }
        with open(out, "a") as fh:
            fh.write(json.dumps(row, default=float) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        done[seed] = row
        if progress:
            progress(
                f"{subject.name} twin {seed}: {hidden.kind} -> {dg['verdict']} "
                f"{[(e['kind'], e['target']) for e in dg['effects']]} ({dg['seconds']:.0f} s)"
            )
    return [done[s] for s in sorted(done) if first_seed <= s < first_seed + n]


def load(path: str | os.PathLike) -> list[dict]:
    """Rows of a results file (a torn last line from a kill is ignored)."""
    rows: dict = {}
    for line in Path(path).read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[row["seed"]] = row  # a seed run twice (a resumed run): the last one counts
    return [rows[s] for s in sorted(rows)]
