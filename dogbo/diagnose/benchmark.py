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
import math
import os
import time
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

from dogbo.diagnose import twins
from dogbo.diagnose.pipeline import diagnose_recordings
from dogbo.diagnose.residual import matched_model

REC_DT = 0.002  # 500 Hz recordings
MIN_CONFIDENCE = 0.5  # an effect at or above this confidence is a confident name


@dataclasses.dataclass
class Subject:
    """A model to benchmark on: MJCF path, excitation and start state."""

    name: str
    xml: Path
    controller: Callable[[mujoco.MjModel, int], twins.Controller]  # (nominal, seed) -> controller
    start: Callable[[mujoco.MjModel, int], tuple[np.ndarray, np.ndarray]]
    stop: Callable[[np.ndarray], bool] | None = None
    duration_s: float = 6.0


def walker_subject() -> Subject:
    """dm_control's planar walker, from the installed package (``pip install dm_control``)."""
    spec = importlib.util.find_spec("dm_control")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("the walker subject needs dm_control installed (pip install dm_control)")
    xml = Path(spec.submodule_search_locations[0]) / "suite" / "walker.xml"

    def start(model: mujoco.MjModel, seed: int):
        return model.qpos0.copy(), np.zeros(model.nv)

    return Subject("walker", xml, twins.pd_gait, start)


def biped_subject(workdir: str | os.PathLike) -> Subject:
    """The dogbo biped without boom, written as an MJCF, walking under the reactive controller."""
    from dogbo.sim.controllers import registry
    from dogbo.sim.robot import build_robot, build_spec
    from dogbo.sim.rollout import initial_state

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    xml = workdir / "biped_no_boom.xml"
    if not xml.exists():
        tmp = xml.with_suffix(".tmp")
        tmp.write_text(build_spec("no_boom").to_xml())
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


def make_twin(subject: Subject, nominal: mujoco.MjModel, seed: int, scales,
              classes: tuple[str, ...] = twins.CLASSES, stratified: bool = False) -> tuple[twins.Twin, list]:
    """The twin of ``seed`` and its four recordings (three training, one held-out)."""
    m, _, _ = matched_model(nominal, REC_DT)
    hidden = twins.draw_hidden(m, seed, *scales, classes=classes, stratified=stratified)
    twin = twins.build_twin(str(subject.xml), nominal, hidden, float(m.opt.timestep))
    rng = np.random.default_rng(10_000 + seed)
    recs = []
    for i in range(4):
        q0, v0 = subject.start(nominal, 100 * seed + i)
        recs.append(twins.record(twin, subject.controller(nominal, 100 * seed + i), q0, v0, subject.duration_s,
                                 REC_DT, rng, name=f"twin{seed}_rec{i}", stop=subject.stop))
    return twin, recs


def pilot(subject: Subject, nominal: mujoco.MjModel):
    """Per-DoF scales (rms speed, inertia) of a clean recording: what effect sizes are scaled by."""
    m, _, _ = matched_model(nominal, REC_DT)
    clean = twins.build_twin(str(subject.xml), nominal, twins.Hidden("clean"), float(m.opt.timestep))
    q0, v0 = subject.start(nominal, 0)
    rec = twins.record(clean, subject.controller(nominal, 0), q0, v0, subject.duration_s, REC_DT,
                       np.random.default_rng(0), stop=subject.stop)
    return twins.pilot_scales(m, rec)


def run(subject: Subject, n: int, out: str | os.PathLike, first_seed: int = 0, nthread: int = 2,
        progress: Callable[[str], None] | None = None, classes: tuple[str, ...] = twins.CLASSES,
        stratified: bool = False, refit: str = "one_step", window_test: bool = True) -> list[dict]:
    """Diagnose ``n`` twins of ``subject`` (seeds ``first_seed…``), appending to ``out`` (JSONL).

    ``classes``: the hidden-effect classes drawn from (``("clean",)`` measures false alarms);
    ``stratified``: cycle through them by seed instead of drawing the class; ``refit``: the
    diagnosis' final fit (``one_step`` or ``multistep``); ``window_test``: its window test.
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
        dg, _ = diagnose_recordings(subject.xml, recs[:3], recs[3:], nthread=nthread, oracle=oracle,
                                    refit=refit, window_test=window_test)
        row = {"subject": subject.name, "seed": seed, "hidden": hidden.as_dict(), "verdict": dg["verdict"],
               "effects": dg["effects"], "unexplained": dg["unexplained"],
               "located": [c for c in dg["located"] if c["significant"]], "fit": dg["fit"], "noise": dg["noise"],
               "trace": dg["selection"]["trace"], "weak_terms": dg["weak_terms"],
               "samples": int(sum(len(r) for r in recs[:3])), "seconds": dg["seconds"], "simulate_s": sim_s,
               "multistep": dg["multistep"]}
        with open(out, "a") as fh:
            fh.write(json.dumps(row, default=float) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        done[seed] = row
        if progress:
            progress(f"{subject.name} twin {seed}: {hidden.kind} -> {dg['verdict']} "
                     f"{[(e['kind'], e['target']) for e in dg['effects']]} ({dg['seconds']:.0f} s)")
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


# -- scoring -------------------------------------------------------------------------------------
def relocate(row: dict) -> dict:
    """A row's ``unexplained`` and ``verdict`` under the current location bars.

    Rows store the cells that were significant when they ran; the bars only ever rose since, and
    the z-score bar is unchanged, so today's significant cells are a subset that these stored
    cells determine. The fit and the named effects do not depend on the bars.
    """
    from dogbo.diagnose import pipeline as D

    def keep(cells: list[dict]) -> list[dict]:
        pooled = {c["dof"] for c in cells if c["phase"] == "all" and c["excess"] > D.LOC_EXCESS_ALL}
        return [c for c in cells if c["dof"] in pooled
                and c["excess"] > (D.LOC_EXCESS_ALL if c["phase"] == "all" else D.LOC_EXCESS_PHASE)]

    row = dict(row)
    row["unexplained"] = keep(row["unexplained"])
    located = keep(row["located"])
    named = [e for e in row["effects"] if e["confidence"] >= D.MIN_SHARE]
    if not named and not located and not row["unexplained"]:
        row["verdict"] = "no_mismatch"
    elif named and not row["unexplained"]:
        row["verdict"] = "named"
    elif named:
        row["verdict"] = "named_and_unexplained"
    else:
        row["verdict"] = "unexplained"
        row["unexplained"] = row["unexplained"] or located
    return row


def _top(row: dict) -> dict | None:
    eff = [e for e in row["effects"] if e["confidence"] >= MIN_CONFIDENCE]
    return max(eff, key=lambda e: e["confidence"]) if eff else None


def _located(effect: dict, hidden: dict) -> bool:
    """The named target is the hidden one, or a body no recording can tell from it (an alias)."""
    return effect["target"] == hidden["target"] or hidden["target"] in effect.get("aliases", ())


def score(rows: list[dict]) -> dict:
    """The benchmark's numbers (see docs/diagnosis.md for their definitions)."""
    rows = [relocate(r) for r in rows]
    by = lambda k: [r for r in rows if r["hidden"]["kind"] == k]  # noqa: E731
    clean = by("clean")
    out: dict = {"twins": len(rows)}
    out["false_positive_rate"] = (float(np.mean([r["verdict"] != "no_mismatch" for r in clean])) if clean else None,
                                  len(clean))
    classes = [k for k in twins.CLASSES if k not in ("clean", "backlash")]
    acc, loc, mag = {}, {}, {}
    errors = []
    for k in classes:
        rs = by(k)
        if not rs:
            continue
        hits = [(_top(r) or {}).get("kind") == k for r in rs]
        acc[k] = (float(np.mean(hits)), len(rs))
        right = [r for r, h in zip(rs, hits) if h]
        if right:
            loc[k] = (float(np.mean([_located(_top(r), r["hidden"]) for r in right])), len(right))
            for r in right:
                e, hd = _top(r), r["hidden"]
                if not _located(e, hd):
                    continue
                true = hd["value"] - hd["nominal"]
                fit = e["value"] - e["nominal"]
                errors.append({"kind": k, "error": abs(fit - true) / abs(true) if true else math.nan,
                               "in_interval": bool(e["interval"][0] <= hd["value"] <= e["interval"][1])})
    out["class_accuracy"] = acc
    out["location_accuracy_given_class"] = loc
    errs = [e["error"] for e in errors if np.isfinite(e["error"])]
    out["median_magnitude_error"] = (float(np.median(errs)) if errs else None, len(errs))
    out["interval_coverage"] = (float(np.mean([e["in_interval"] for e in errors])) if errors else None, len(errors))
    for k in classes:
        ek = [e["error"] for e in errors if e["kind"] == k and np.isfinite(e["error"])]
        if ek:
            mag[k] = (float(np.median(ek)), len(ek))
    out["median_magnitude_error_by_class"] = mag
    timing = by("actuator_delay") + by("actuator_lag")
    told = [r for r in timing if (_top(r) or {}).get("kind") in ("actuator_delay", "actuator_lag")]
    out["delay_vs_lag"] = (float(np.mean([_top(r)["kind"] == r["hidden"]["kind"] for r in told])) if told else None,
                           len(told))
    gaps = []
    for r in rows:
        f = r["fit"]["heldout_one_step_nrmse"]
        if r["hidden"]["kind"] in ("clean", "backlash") or f["oracle"] is None:
            continue
        gap = f["before"] - f["oracle"]
        gaps.append((gap, f["before"] - f["after"]))
    if gaps:
        g = np.array(gaps)
        big = g[:, 0] > 0.01  # twins where the oracle is measurably better than the nominal model
        out["oracle_gap_closed"] = (float(g[big, 1].sum() / g[big, 0].sum()) if big.any() else None, int(big.sum()))
        out["oracle_gap_closed_median"] = (float(np.median(g[big, 1] / g[big, 0])) if big.any() else None, int(big.sum()))
    bl = by("backlash")
    if bl:
        out["backlash_confident_wrong_name"] = (float(np.mean([_top(r) is not None for r in bl])), len(bl))
        out["backlash_located_unexplained"] = (float(np.mean([
            any(u["dof"] == r["hidden"]["target"] for u in r["unexplained"]) for r in bl])), len(bl))
    out["seconds_median"] = float(np.median([r["seconds"] for r in rows])) if rows else None
    return out


def confusion(rows: list[dict]) -> tuple[list[str], list[str], np.ndarray]:
    """Counts of hidden class (rows) x top named class (columns; ``none`` = nothing named)."""
    hidden = [k for k in twins.CLASSES if any(r["hidden"]["kind"] == k for r in rows)]
    named = [k for k in twins.CLASSES if k not in ("clean", "backlash")] + ["damping_quadratic", "none"]
    mat = np.zeros((len(hidden), len(named)), int)
    for r in rows:
        t = _top(r)
        col = named.index(t["kind"]) if t and t["kind"] in named else named.index("none")
        mat[hidden.index(r["hidden"]["kind"]), col] += 1
    return hidden, named, mat
