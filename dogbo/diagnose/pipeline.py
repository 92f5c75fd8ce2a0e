"""``diagnose``: locate where a model and recordings differ, name the missing physics, fit it, prove it.

Pipeline (each step in its own module):

1. load and validate the recordings (:mod:`.recordings`), split train / held-out by trajectory;
2. teacher-forced one-step residuals of the nominal model (:mod:`.residual`);
3. the sensor noise, given or estimated, and the residual floor it implies (:mod:`.noise`);
4. location: residual power over the floor per DoF x contact phase;
5. selection and fit of named MuJoCo terms from the automatic library (:mod:`.candidates`,
   :mod:`.fit`), with re-linearisation after each accepted term and a joint refit; front
   runners below the one-step bar, and the best of the library on a window screen, get a window
   test on open-loop windows (:mod:`.multistep`, ``mujoco.sysid``), which can also refit all
   named terms (``refit="multistep"``);
6. the held-out recordings judge the named terms: a secondary term they do not need is dropped
   (the terms kept are refit without it), and a term their open-loop windows do not need is refuted;
   what is left above the floor is reported as unexplained, located;
7. held-out evidence: one-step NRMSE (1.0 = the noise floor) and open-loop rollout error, before
   and after; the corrected MJCF (:mod:`.model_modifier`) and a report.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numpy as np

from dogbo.diagnose import candidates as cand_mod
from dogbo.diagnose import multistep as ms_mod
from dogbo.diagnose.fit import REFLOOR, WARMUP_S, Budget, Fitter, Selection
from dogbo.diagnose.model_modifier import apply_effect
from dogbo.diagnose.noise import calibrate_floor, cell_excess, estimate_noise, qvel_noise
from dogbo.diagnose.recordings import MIN_SAMPLES, Recording, RecordingError, load_recordings, split_by_trajectory
from dogbo.diagnose.report import write_report
from dogbo.diagnose.residual import OneStep, contact_phases, dof_names, rollout_error

LOC_Z = 8.0  # a cell is significant above this z-score of its excess power ...
LOC_EXCESS_ALL = 4.0  # ... and this relative excess over the floor, pooled over phases; a
LOC_EXCESS_PHASE = 8.0  # phase cell needs this, and its DoF's pooled row significant. The floor is
# exact on smooth dynamics but not where constraints switch with the noise (contacts, joint limits);
# the bars sit above what clean twins show there (docs/diagnosis.md, "The blind benchmark")
MIN_SHARE = 0.5  # a term with a lower confidence is not named
COMPLETE_NRMSE = 1.3  # a fit leaving the one-step NRMSE above this is incomplete (confidences shrink)
# ... unless it leaves a lot (its weighted sum of squares above the floor's by more than COMPLETE_LEFT)
# while explaining most of the mismatch: a fit leaving more is judged by the share of the nominal
# model's excess it explains, complete from EXPLAINED_HI, not at all below EXPLAINED_LO. Where
# constraints switch under the noise (a robot slipping on a slippery floor, falling) the floor
# is low by a factor: there even the true model leaves the NRMSE well above 1.3 (docs/diagnosis.md)
COMPLETE_LEFT = COMPLETE_NRMSE**2 - 1.0
EXPLAINED_LO, EXPLAINED_HI = 0.2, 0.5
# a named term besides the one the held-out data need most keeps its confidence only if the held-out
# evidence for it (given the others) is at least this share of that term's: a small term beside a
# large one is where the large one's misfit looks like a second effect (docs/diagnosis.md)
HELD_SHARE = 0.1
# every named term must also be needed by the held-out recordings' open-loop windows of this length
# (whitened by the sensor noise, the other named terms in): a term that improves one-step predictions
# but makes 0.1 s predictions worse is the nearest name of something else (an effect outside the
# library, e.g. backlash), or a companion compensating another term, not the dynamics
HELD_WINDOW_S = 0.1
# a fit that leaves located structure (verdict named_and_unexplained) states no name above this: the
# names may be the nearest names of something the library lacks (a cheetah shin's backlash was named
# ground stiffness at 0.999 beside a located excess of 40x the floor at the same leg)
UNEXPLAINED_CAP = 0.75
#: terms over the bar that all end refuted or weak report a mismatch only where the worst DoF's
#: pooled excess stands this many standard errors above the floor, counting the floor's own
#: level (an estimated noise is known to a few per cent; a floor 3 % low makes every DoF 3 % "excess"),
#: on the training recordings and again, at the same DoF, on the held-out ones over their own floor
#: (the floor around smoothed states can be biased on one trajectory's contacts: 7 of 20 clean hopper
#: twins reach 12-58 % at a joint, 4-18 standard errors, and 0.7 standard errors or less at that
#: joint held out on all but one, at 3.2)
FLOOR_Z = 3.0
ROLLOUT_HORIZON_S = 0.1
REFITS = ("one_step", "multistep")
VERDICTS = ("no_mismatch", "named", "named_and_unexplained", "unexplained")
# what the stages after the search cost, in units of one one-step replay of the training set
# (joint refit, completeness, held-out floor and evidence): the budget's search ends this early
# (the joint refit alone took 72 replays at 3 terms and 123 at 8 on cheetah twins: at 30, dev3
# 9709 finished 1.7 s past its reserve and ended at 61.5 s)
FINISH_REPLAYS = 50.0
FINISH_FLOORS = 0.5  # ... plus this many training-set floor calibrations (the held-out floor)
# ... plus this many replays per accepted term (the joint refit's sensitivities, the held-out need
# and windows of each term; cheetah twins with 3-8 terms spent 9-16 replays per term there, and at
# 12 a cheetah backlash twin's joint refit of 8 terms, 8.8 s, ended it at 61.3 s of its 60)
FINISH_REPLAYS_PER_TERM = 16.0
# ... plus this many training-set floor calibrations once a ground term or contact offset has been
# accepted (the floor at the jointly refit values, and the held-out floor on the corrected model):
# a cheetah twin on ground stiffness spent 9.0 s finishing against 6.5 s reserved without it
FINISH_REFLOORS = 1.5
# the survivors' refit (terms the held-out need kept, refit without the ones it dropped) is priced
# at the search's joint refit (this many replays if none was measured) per prediction, and started
# only if it and the rest of the finish end within the budget: this many replays (their held-out
# windows, the corrected model's residuals and rollouts: 0.4-1.0 s on cheetah twins, about 6-14
# replays) and the held-out floor again where contacts changed
SURVIVOR_PRIOR = 12.0
SURVIVOR_REST = 16.0


def check_budget(budget_s: float | None) -> None:
    """A budget is a positive, finite number of seconds (or ``None``: no budget)."""
    if budget_s is not None and not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"budget_s must be a positive number of seconds; got {budget_s!r}")


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def significant(excess: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Which (phase + pooled row) x DoF cells are significant (see the LOC_* bars)."""
    pooled = (z[-1] > LOC_Z) & (excess[-1] > LOC_EXCESS_ALL)
    out = (z > LOC_Z) & (excess > LOC_EXCESS_PHASE) & pooled[None, :]
    out[-1] = pooled
    return out


def _cells(excess: np.ndarray, z: np.ndarray, names: list[str], phases: list[str]) -> list[dict]:
    out = []
    sig = significant(excess, z)
    for p, ph in enumerate(phases + ["all"]):
        for d, dof in enumerate(names):
            out.append(
                {
                    "dof": dof,
                    "phase": ph,
                    "excess": float(excess[p, d]),
                    "z": float(z[p, d]),
                    "significant": bool(sig[p, d]),
                }
            )
    return out


def check_lengths(train: list[Recording], heldout: list[Recording]) -> None:
    """Training recordings must outlast the unfitted start; held-out ones the rollout horizon."""
    for rec in train:
        need = WARMUP_S + MIN_SAMPLES * rec.dt
        if rec.duration_s < need:
            raise RecordingError(
                f"{rec.name}: {rec.duration_s:.3g} s long; a training recording needs at least "
                f"{need:.3g} s (its first {WARMUP_S:g} s only seed the actuator history)"
            )
    for rec in heldout:
        if rec.duration_s < 2 * ROLLOUT_HORIZON_S:
            raise RecordingError(
                f"{rec.name}: {rec.duration_s:.3g} s long; a held-out recording needs at least "
                f"{2 * ROLLOUT_HORIZON_S:g} s (open-loop windows of {ROLLOUT_HORIZON_S:g} s)"
            )


def confidence(dofs: tuple[int, ...], ex_before: np.ndarray, ex_after: np.ndarray, nv: int) -> tuple[float, dict]:
    """Share of the excess power at a term's DoFs that the fit removes, in [0, 1].

    Excess is taken per contact phase (not the pooled row) and relative to the level of the DoFs
    the term does not act on (their after-fit excess: the floor's own calibration error), so a
    term that explains its joint fully scores ~1 and one that leaves structure behind (an effect
    outside the library fitted by the nearest name) scores low. Terms without DoFs (mass,
    ground) are judged on all DoFs.
    """
    cols = list(dofs) or list(range(nv))
    rest = [d for d in range(nv) if d not in cols]
    level = float(np.median(ex_after[:-1, rest])) if rest else 0.0
    before = np.clip(ex_before[:-1, cols] - level, 0, None).sum()
    after = np.clip(ex_after[:-1, cols] - level, 0, None).sum()
    share = float(np.clip(1.0 - after / before, 0.0, 1.0)) if before > 0 else 0.0
    return share, {"before": float(before), "after": float(after), "level": level}


def completeness(nr_after: float, sse_nominal: float, sse_final: float, sse_floor: float) -> tuple[float, dict]:
    """How complete the fitted terms are, in [0, 1] (confidences are multiplied by it), and why.

    A fit leaving the weighted sum of squares within :data:`COMPLETE_LEFT` of the floor's is judged
    by its one-step NRMSE (1.0 = the floor) against :data:`COMPLETE_NRMSE`; one leaving more, by
    the share of the nominal model's excess it explains (:data:`EXPLAINED_LO`..:data:`EXPLAINED_HI`):
    an effect outside the library fitted by its nearest names leaves most of it (a walker ankle's
    backlash: 10 %), a library effect whose regime the floor underestimates little (the biped on a
    floor at 0.15x friction: 95 %).
    """
    absolute = float(min(1.0, (COMPLETE_NRMSE**2 - 1.0) / max(nr_after**2 - 1.0, 1e-12)))
    left = sse_final / sse_floor - 1.0 if sse_floor > 0 else math.inf
    excess = sse_nominal - sse_floor
    explained = float((sse_nominal - sse_final) / excess) if excess > 0 else 0.0
    if left <= COMPLETE_LEFT:
        value, rule = absolute, "nrmse"
    else:
        value = float(np.clip((explained - EXPLAINED_LO) / (EXPLAINED_HI - EXPLAINED_LO), 0.0, 1.0))
        rule = "explained"
    return value, {"rule": rule, "nrmse_rule": absolute, "left": left, "explained": explained}


def decide(
    effects: list[dict],
    located: list[dict],
    unexplained: list[dict],
    refuted: bool,
    weak: bool,
    worst: tuple[str, float, float],
    floor_se: float = 0.0,
    held_worst: tuple[float, float] | None = None,
) -> tuple[str, list[dict]]:
    """The verdict and the unexplained cells; caps ``effects``' confidences beside unexplained ones.

    ``located``: the nominal model's cells (``significant`` marks those over the bars);
    ``unexplained``: the significant cells left after the named terms; ``refuted`` / ``weak``:
    whether the search accepted terms (each over the bar) that the held-out windows refuted or
    that ended below :data:`MIN_SHARE`; ``worst``: the non-root DoF with the largest pooled
    excess, that excess (``P/P_floor - 1``) and its z-score over the floor replicates, where such a
    mismatch is reported; ``floor_se``: the relative standard error of the floor's power (0 for
    declared noise). Such terms with the worst excess within :data:`FLOOR_Z` standard errors of
    the floor (its replicates' spread and ``floor_se`` together) mean a floor estimated a little
    low, not a mismatch: ``no_mismatch``. ``held_worst``: the same DoF's pooled excess and z-score
    on the held-out recordings over their own floor (None: not measured); an excess there within
    :data:`FLOOR_Z` standard errors means the training excess did not replicate (a floor biased on
    the training trajectories): ``no_mismatch`` too.
    """
    if effects and not unexplained:
        return "named", unexplained
    if effects:
        for e in effects:
            e["confidence"] = min(e["confidence"], UNEXPLAINED_CAP)
        return "named_and_unexplained", unexplained
    if unexplained:
        return "unexplained", unexplained
    cells = [{k: c[k] for k in ("dof", "phase", "excess")} for c in located if c["significant"]]
    if cells:  # located before, nothing named, nothing left: report where it was
        return "unexplained", cells
    replicated = held_worst is None or not within_floor(held_worst[0], held_worst[1], floor_se)
    if (refuted or weak) and not within_floor(worst[1], worst[2], floor_se) and replicated:
        # the search found structure far above the noise (terms over the bar) that no library term
        # describes confidently (refuted on the held-out windows, or weak): a mismatch, reported
        # where the excess is largest, never "no mismatch"
        return "unexplained", [{"dof": worst[0], "phase": "all", "excess": worst[1], "refuted": refuted, "terms": True}]
    return "no_mismatch", []


def floor_sd(excess: float, z: float, floor_se: float) -> float:
    """Standard error of a pooled excess over the floor: its replicates' spread (``excess / z``)
    and the floor level's own relative error ``floor_se``, together."""
    sampling = abs(excess / z) if z != 0 else 0.0
    return math.hypot(sampling, floor_se)


def within_floor(excess: float, z: float, floor_se: float) -> bool:
    """Whether ``excess`` is within :data:`FLOOR_Z` standard errors of the floor (:func:`floor_sd`).
    A floor of unknown level (a non-finite ``floor_se``: the noise could not be estimated) vouches
    for nothing: False."""
    if not math.isfinite(floor_se):
        return False
    return excess <= FLOOR_Z * floor_sd(excess, z, floor_se)


def replicated_worst(
    excess: np.ndarray, z: np.ndarray, held_excess: np.ndarray, held_z: np.ndarray, dofs: list[int], floor_se: float
) -> int:
    """The DoF (of ``dofs``) with the largest training ``excess`` among those over the floor's
    margin (:func:`within_floor`) on the training and on the held-out recordings alike; of all
    ``dofs`` if none is. Arrays: pooled excess and z-score per DoF, ``(nv,)``."""
    both = [
        d
        for d in dofs
        if not within_floor(float(excess[d]), float(z[d]), floor_se)
        and not within_floor(float(held_excess[d]), float(held_z[d]), floor_se)
    ]
    return max(both or dofs, key=lambda d: float(excess[d]))


def _nrmse(engine: OneStep, floor, phase: np.ndarray, model, timing) -> float:
    """RMS of the one-step residual in units of the floor (its cell's power): 1.0 = noise only."""
    r = engine.residual(model, timing)
    return float(math.sqrt(np.mean(r * r / np.maximum(floor.power[phase], 1e-300))))


def _oracle_nrmse(m, cands, held: OneStep, hphase, nphase: int, hfloor, sq: float, sv: float, oracle) -> float:
    """Held-out one-step NRMSE of ``m`` with the true effects ``oracle``, measured as the corrected
    model's is: over the model's own floor where its contacts differ (a ground term), else over the
    nominal model's held-out floor ``hfloor``. (Over the nominal floor, a ground twin's oracle looked
    better than the truth fitted exactly: a cheetah ground friction × 0.16 named at × 0.17 "closed"
    76 % of the oracle's gap, 101 % over the same floors.)"""
    h = float(m.opt.timestep)
    om, ot = cand_mod.apply(m, [theta_of(cands, e, h) for e in oracle])
    floor = hfloor
    if any(e.get("physics", e["kind"]) in REFLOOR for e in oracle):
        floor = calibrate_floor(held, hphase, nphase, sq, sv, seed=1, model=om)
    return _nrmse(held, floor, hphase, om, ot)


def oracle_nrmse(
    model_path: str | os.PathLike,
    train: list[Recording],
    heldout: list[Recording],
    oracle: list[dict],
    noise_qpos: float,
    noise_qvel: float,
    nthread: int = 1,
) -> float:
    """The held-out one-step NRMSE of the model with the true effects ``oracle`` (``{kind, target,
    value}``), as :func:`diagnose_recordings` reports it in ``fit.heldout_one_step_nrmse.oracle``
    at the noise levels it used: blind benchmarks only, e.g. to re-score stored rows."""
    nominal = mujoco.MjModel.from_xml_path(str(model_path))
    engine = OneStep(nominal, train, nthread=nthread)
    held = OneStep(nominal, heldout, nthread=nthread)
    try:
        _, phases = engine.phases()
        extra = tuple(sorted({e["physics"] for e in oracle if "physics" in e} & set(cand_mod.OPTIONAL)))
        cands = cand_mod.library(engine.model, engine.qpos, engine.qvel, train[0].dt, extra=extra)
        hphase, _ = contact_phases_like(held, phases)
        hfloor = calibrate_floor(held, hphase, len(phases), noise_qpos, noise_qvel, seed=1)
        return _oracle_nrmse(engine.model, cands, held, hphase, len(phases), hfloor, noise_qpos, noise_qvel, oracle)
    finally:
        engine.close()
        held.close()


def theta_of(cands: list, effect: dict, timestep: float) -> tuple:
    """The library candidate and parameter reproducing an effect given in reported units."""
    kind = effect.get("physics", effect["kind"])
    for c in cands:
        if c.kind == kind and c.target == effect["target"]:
            v = float(effect["value"])
            if c.kind in cand_mod.ADDITIVE or c.kind == "contact_offset":
                return c, v - c.nominal
            if c.kind == "actuator_delay":
                return c, round(v / timestep)
            if c.kind == "actuator_lag":
                return c, v
            return c, v / c.nominal - 1.0
    for c in cands:  # a body that is an alias of a mass candidate: the same change in kg
        if c.kind == "mass" == effect["kind"] and effect["target"] in c.aliases:
            return c, (float(effect["value"]) - float(effect["nominal"])) / c.nominal
    raise ValueError(f"no candidate {effect['kind']}:{effect['target']} in the library")


def diagnose_recordings(
    model_path: str | os.PathLike,
    train: list[Recording],
    heldout: list[Recording],
    noise_qpos: float | None = None,
    noise_qvel: float | None = None,
    nthread: int = 2,
    progress: Callable[[str], None] | None = None,
    oracle: list[dict] | None = None,
    extra_terms: Sequence[str] = (),
    refit: str = "one_step",
    window_test: bool = True,
    budget_s: float | None = None,
) -> tuple[dict, dict]:
    """Diagnose ``model_path`` against recordings; return ``(diagnosis, extras)``.

    ``diagnosis`` is the content of ``diagnosis.json`` without ``corrected_model``; ``extras``
    holds arrays for the report. ``oracle``: the true effects as ``{kind, target, value}`` (blind
    benchmarks only), to fill ``fit.heldout_one_step_nrmse.oracle``. ``extra_terms``: opt-in
    candidate kinds (:data:`dogbo.diagnose.candidates.OPTIONAL`, e.g. ``contact_offset``).
    ``refit``: ``one_step`` (the selection's joint fit), or ``multistep``: the named terms refit
    together on open-loop windows with ``mujoco.sysid`` (:mod:`dogbo.diagnose.multistep`).
    ``window_test``: front runners below the one-step bar are tested on open-loop windows
    (:meth:`dogbo.diagnose.multistep.Windows.test`) and accepted on a large enough gain.
    ``budget_s``: seconds for the whole diagnosis; the search stops gracefully where its share
    runs out (the stages after it are reserved their measured cost) and ``budget`` in the result
    lists what it skipped.
    """
    if refit not in REFITS:
        raise ValueError(f"unknown refit {refit!r}; choose one of {', '.join(REFITS)}")
    check_budget(budget_s)
    t0 = time.perf_counter()
    say = progress or (lambda _msg: None)
    check_lengths(train, heldout)
    nominal = mujoco.MjModel.from_xml_path(str(model_path))
    engine = OneStep(nominal, train, nthread=nthread)
    m = engine.model
    names = dof_names(m)
    estimated = noise_qpos is None or noise_qvel is None
    est_q, _ = estimate_noise(train, m, engine.substeps)
    est_v, est_v_se = qvel_noise(engine, est_q if noise_qpos is None else float(noise_qpos))
    floor_se = est_v_se if noise_qvel is None else 0.0  # a declared noise is taken as exact
    sq = est_q if noise_qpos is None else float(noise_qpos)
    sv = est_v if noise_qvel is None else float(noise_qvel)
    say("contact phases")
    phase, phases = engine.phases()
    say("noise floor")
    t_floor = time.perf_counter()
    floor = calibrate_floor(engine, phase, len(phases), sq, sv)
    t_replay = time.perf_counter()
    t_floor = t_replay - t_floor
    r0 = engine.residual()
    t_replay = time.perf_counter() - t_replay
    reserve = FINISH_REPLAYS * t_replay + FINISH_FLOORS * t_floor
    budget = Budget(
        None if budget_s is None else budget_s - (time.perf_counter() - t0) - reserve,
        per_term=FINISH_REPLAYS_PER_TERM * t_replay,
        replay_s=t_replay,
        refloor_s=FINISH_REFLOORS * t_floor,
        floor_s=t_floor,
    )
    ex0, z0 = cell_excess(r0, floor, phase, len(phases))
    located = _cells(ex0, z0, names, phases)
    cands = cand_mod.library(m, engine.qpos, engine.qvel, train[0].dt, extra=tuple(extra_terms))
    # the window test whitens by both noises; an estimate of zero for one (it happens when a large
    # mismatch swamps the estimator) leaves it to the one-step evidence alone
    window_test = bool(window_test and sq > 0 and sv > 0)
    windows = ms_mod.Windows(m, train, sq, sv, nthread=nthread) if window_test else None
    fitter = Fitter(
        engine,
        cands,
        floor,
        progress=say,
        refloor=lambda model: calibrate_floor(engine, phase, len(phases), sq, sv, model=model),
        confirm=windows.test if windows is not None else None,
        window_screen=windows.screen if windows is not None else None,
        prepare=windows.prepare if windows is not None else None,
        budget=budget,
    )
    try:
        sel: Selection = fitter.select()
    finally:
        if windows is not None:
            windows.close()
    lap = _Laps()  # what each stage after the search costs (``budget.finish_stages_s``)
    # completeness: does the fitted model bring the training residual down to the noise floor?
    # An effect outside the library (backlash) is fitted by several nearest names and leaves the
    # residual far above it; then no name is confident.
    all_after, timing_all = cand_mod.apply(m, [(t.cand, t.theta) for t in sel.terms])
    r_all = engine.residual(all_after, timing_all)
    # a contact offset changes which contacts exist, and contacts carry sensor noise with a larger
    # gain: the fitter then recalibrated the floor on the corrected contacts, the floor to reach
    floor_after = floor
    if fitter.floor is not floor:  # recalibrated at acceptance; again at the jointly refitted values
        floor_after = calibrate_floor(engine, phase, len(phases), sq, sv, model=all_after)
    nr_after = float(math.sqrt(np.mean(r_all**2 / np.maximum(floor_after.power[phase], 1e-300))))
    complete, complete_detail = completeness(nr_after, sel.sse_nominal, sel.sse_final, sel.sse_floor)
    for t in sel.terms:
        t.share *= complete
    conf_detail = [
        {"term": f"{t.cand.kind}:{t.cand.target}", "evidence": t.evidence, "confidence": t.share} for t in sel.terms
    ]
    named = [t for t in sel.terms if t.share >= MIN_SHARE]
    weak = [t for t in sel.terms if t.share < MIN_SHARE]
    lap("completeness")
    held = OneStep(nominal, heldout, nthread=nthread)
    hphase, hphases = contact_phases_like(held, phases)
    hfloor = calibrate_floor(held, hphase, len(phases), sq, sv, seed=1)
    lap("heldout_floor")
    need = {}
    survivors = None
    if len(named) > 1:
        # secondary terms the held-out data do not need are not confident (HELD_SHARE)
        ts = [(t.cand, t.theta) for t in named]
        for i, t in enumerate(named):
            need[f"{t.cand.kind}:{t.cand.target}"] = heldout_need(held, hfloor, ts, i)
        ref = max(need.values())
        if ref > 0:
            for t in named:
                k = f"{t.cand.kind}:{t.cand.target}"
                t.share *= float(np.clip(need[k] / (HELD_SHARE * ref), 0.0, 1.0))
                conf_detail[[c["term"] for c in conf_detail].index(k)]["confidence"] = t.share
        dropped = [t for t in named if t.share < MIN_SHARE]
        weak += dropped
        named = [t for t in named if t.share >= MIN_SHARE]
        lap("heldout_need")
        if dropped and named:
            # the survivors were fitted beside the dropped terms (a compensating pair: a contact
            # stiffness beside a damping that offsets it); alone they are refit before they are judged
            left = math.inf if budget_s is None else budget_s - (time.perf_counter() - t0)
            # after it: the held-out windows of the kept terms, the corrected model's residuals and
            # rollouts, and (contacts changed) the held-out floor again
            rest = SURVIVOR_REST * t_replay + (lap.seconds["heldout_floor"] if floor_after is not floor else 0.0)
            survivors = _refit_survivors(
                fitter, named, len(sel.terms), budget, left, rest, SURVIVOR_PRIOR * t_replay, say
            )
            lap("survivors_refit")
    multistep = None
    if refit == "multistep" and named and not (sq > 0 and sv > 0):
        multistep = {"skipped": f"the windows are whitened by both noises; qpos {sq:.3g}, qvel {sv:.3g}"}
    elif refit == "multistep" and named and budget.over():
        budget.skip("the multi-step refit (the one-step values stand)")
        multistep = {"skipped": "the budget ran out before it"}
    elif refit == "multistep" and named:
        say("multi-step refit")
        one_step = {f"{t.cand.kind}:{t.cand.target}": [t.theta, t.lo, t.hi] for t in named}
        ms = ms_mod.refit(m, train, [(t.cand, t.theta) for t in named], sq, sv, nthread=nthread)
        for t, th, lo, hi in zip(named, ms.thetas, ms.lo, ms.hi):
            if math.isnan(lo):  # a delay: whole steps, the one-step fit stands
                continue
            # the wider of the two intervals around the refit value: the window residuals' t-interval
            # assumes the named terms are the whole story, the one-step one also covers model error
            t.lo = max(min(lo, th - (t.theta - t.lo)), t.cand.lower())
            t.hi = max(hi, th + (t.hi - t.theta))
            t.theta = th
        multistep = {**ms.as_dict(), "one_step": one_step}
        lap("multistep_refit")
    held_window: dict[str, float] = {}
    refuted: list = []
    if named and sq > 0 and sv > 0:
        say("held-out windows")
        held_window = heldout_window_need(m, heldout, [(t.cand, t.theta) for t in named], sq, sv, nthread)
        for t in named:
            k = f"{t.cand.kind}:{t.cand.target}"
            if not held_window[k] > 0:
                t.share = 0.0
                conf_detail[[c["term"] for c in conf_detail].index(k)]["confidence"] = 0.0
                refuted.append(t)
        weak += refuted
        named = [t for t in named if t not in refuted]
        lap("heldout_windows")
    terms = [(t.cand, t.theta) for t in named]
    after, timing = cand_mod.apply(m, terms)
    r1 = engine.residual(after, timing)
    ex1, z1 = cell_excess(r1, floor_after, phase, len(phases))
    unexplained = [
        {k: c[k] for k in ("dof", "phase", "excess")} for c in _cells(ex1, z1, names, phases) if c["significant"]
    ]
    h = float(m.opt.timestep)
    effects = []
    for t in named:
        c = t.cand
        lo, hi = sorted((c.value(t.lo, h), c.value(t.hi, h)))
        effects.append(
            {
                "kind": "other" if c.kind in cand_mod.OPTIONAL else c.kind,
                "target": c.target,
                "nominal": c.value(0.0, h) if c.kind not in cand_mod.TIMING else 0.0,
                "value": c.value(t.theta, h),
                "unit": c.unit,
                "interval": [lo, hi],
                "confidence": round(t.share, 3),
                "aliases": list(c.aliases),
            }
        )
        if c.kind in cand_mod.OPTIONAL:
            effects[-1]["physics"] = c.kind
    movable = [d for d in range(m.nv) if not cand_mod.root_joint(m, int(m.dof_jntid[d]))] or list(range(m.nv))
    # the held-out recordings over their own floor: a mismatch stands above the floor at the same
    # DoF there too; the worst DoF is the one with the largest training excess among those that do
    # (of all of them if none does: the verdict then says no mismatch)
    r_held = held.residual()
    exh, zh = cell_excess(r_held, hfloor, hphase, len(phases))
    worst = replicated_worst(ex0[-1], z0[-1], exh[-1], zh[-1], movable, floor_se)
    worst_cell = (names[worst], float(ex0[-1, worst]), float(z0[-1, worst]))
    held_worst = (float(exh[-1, worst]), float(zh[-1, worst]))
    verdict, unexplained = decide(
        effects, located, unexplained, bool(refuted), bool(weak), worst_cell, floor_se, held_worst
    )
    lap("corrected_residual")
    say("held-out evidence")
    before = float(math.sqrt(np.mean(r_held * r_held / np.maximum(hfloor.power[hphase], 1e-300))))
    if floor_after is not floor:  # contacts changed: the corrected model's own floor is 1.0
        after_h = _nrmse(
            held, calibrate_floor(held, hphase, len(phases), sq, sv, seed=1, model=after), hphase, after, timing
        )
    else:
        after_h = _nrmse(held, hfloor, hphase, after, timing)
    lap("heldout_nrmse")
    oracle_v = None if oracle is None else _oracle_nrmse(m, cands, held, hphase, len(phases), hfloor, sq, sv, oracle)
    lap("oracle")
    rb = rollout_error(held, held.model, None, ROLLOUT_HORIZON_S)
    ra = rollout_error(held, after, timing, ROLLOUT_HORIZON_S)
    lap("rollouts")
    engine.close()
    held.close()
    diagnosis = {
        "verdict": verdict,
        "located": located,
        "effects": effects,
        "unexplained": unexplained,
        "fit": {
            "heldout_one_step_nrmse": {"before": before, "after": after_h, "oracle": oracle_v},
            "heldout_rollout_error": {"horizon_s": ROLLOUT_HORIZON_S, "before": rb, "after": ra},
        },
        "noise": {
            "qpos": sq,
            "qvel": sv,
            "estimated": estimated,
            "estimate": {"qpos": est_q, "qvel": est_v, "qvel_power_se": est_v_se if math.isfinite(est_v_se) else None},
        },
        "model": {
            "path": str(model_path),
            "timestep_s": h,
            "substeps": engine.substeps,
            "note": engine.note,
            "recording_step_s": train[0].dt,
        },
        "recordings": {"train": [r.name for r in train], "heldout": [r.name for r in heldout]},
        "phases": phases,
        "weak_terms": [
            {"kind": t.cand.kind, "target": t.cand.target, "value": t.cand.value(t.theta, h), "share": t.share}
            for t in weak
        ],
        "selection": {
            "trace": sel.trace,
            "confidence": conf_detail,
            "train_nrmse_after_all_terms": nr_after,
            "completeness": complete,
            "completeness_detail": complete_detail,
            "heldout_need": need,
            "heldout_window_need": held_window,
            "survivors_refit": survivors,
            "refuted_on_heldout_windows": [f"{t.cand.kind}:{t.cand.target}" for t in refuted],
            "sse_nominal": sel.sse_nominal,
            "sse_final": sel.sse_final,
            "sse_floor": sel.sse_floor,
            "worst_dof": {
                "dof": worst_cell[0],
                "excess": worst_cell[1],
                "z": worst_cell[2],
                "floor_se": floor_se if math.isfinite(floor_se) else None,
                "sd": floor_sd(*worst_cell[1:], floor_se) if math.isfinite(floor_se) else None,
                "heldout_excess": held_worst[0],
                "heldout_z": held_worst[1],
                "heldout_sd": floor_sd(*held_worst, floor_se) if math.isfinite(floor_se) else None,
            },
        },
        "multistep": multistep,
        "window_test": window_test,
        "budget": {
            "budget_s": budget_s,
            "reserve_s": reserve + budget.per_term * budget.terms + budget.refloor_s * budget.refloored
            if budget_s is not None
            else None,
            "finish_s": None if budget.search_end is None else time.perf_counter() - budget.search_end,
            "search_slack_s": None if budget.slack is None or math.isinf(budget.slack) else budget.slack,
            "step_costs_s": dict(budget.costs),
            "finish_stages_s": lap.seconds,
            "hit": budget.hit,
            "skipped": budget.skipped,
        },
        "seconds": time.perf_counter() - t0,
    }
    extras = {
        "excess_before": ex0,
        "excess_after": ex1,
        "dof_names": names,
        "phases": phases,
        "heldout": heldout,
        "after": after,
        "timing": timing,
        "nominal": held.model,
        "effects": effects,
    }
    return diagnosis, extras


class _Laps:
    """Seconds per named stage: each call charges the time since the previous one to ``name``."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self._last
        self._last = now


def _refit_survivors(
    fitter: Fitter,
    named: list,
    n_accepted: int,
    budget: Budget,
    left_s: float,
    rest_s: float,
    prior_s: float,
    say: Callable[[str], None],
) -> dict:
    """Jointly refit the named terms the held-out need kept (in place), without the ones it dropped.

    Returns their reported values before and after (``{"kind:target": [before, after]}``), or why
    the refit was skipped. It is priced at the search's own joint refit of ``n_accepted`` terms
    (``prior_s`` if none was measured), scaled by the predictions per Gauss-Newton step (two plus
    one per term), and started only if it and ``rest_s`` (the finish after it) end within
    ``left_s`` seconds.
    """
    cost = budget.expect("joint_refit", prior_s) * (len(named) + 2) / (n_accepted + 2)
    if cost + rest_s > left_s:
        budget.skip("the refit of the terms the held-out data need (their values beside the dropped ones stand)")
        return {"skipped": f"expected {cost:.1f} s and {rest_s:.1f} s after it, {max(left_s, 0.0):.1f} s left"}
    say("refit of the terms the held-out data need")
    h = fitter.h
    before = [t.cand.value(t.theta, h) for t in named]
    refit, _ = fitter.joint_refit([(t.cand, t.theta) for t in named])
    for t, r in zip(named, refit):
        t.theta, t.lo, t.hi, t.dsse = r.theta, r.lo, r.hi, r.dsse
    return {f"{t.cand.kind}:{t.cand.target}": [b, t.cand.value(t.theta, h)] for b, t in zip(before, named)}


def heldout_need(held: OneStep, hfloor, terms: list, i: int, warmup_s: float = WARMUP_S) -> float:
    """Signed held-out evidence that term ``i`` of ``terms`` is needed given the others.

    ``d`` is what the term changes in the held-out one-step predictions, ``r`` the held-out
    residual without it (raw: see :class:`dogbo.diagnose.noise.Floor`): ``T = sign(a) a² / (κ Σ w d²)`` with
    ``a = Σ w d r`` and ``κ`` the same statistic's level on the held-out floor replicates (at least
    1), weights the floor's. χ²₁-like when the held-out data do not need the term (a term fitted to
    noise, or to structure of the training recordings only); about the held-out share of its
    training evidence when they do. Negative: the held-out data ask for the opposite change.
    """
    others = [t for k, t in enumerate(terms) if k != i]
    with_m, with_t = cand_mod.apply(held.model, terms)
    wo_m, wo_t = cand_mod.apply(held.model, others)
    pred_with = held.predict(with_m, with_t)[1]
    pred_wo = held.predict(wo_m, wo_t)[1]
    keep = (held.t_index * held.recordings[0].dt >= warmup_s)[:, None]
    w = np.where(keep, 1.0 / hfloor.var, 0.0)
    d = pred_with - pred_wo
    r = held.qvel_next - pred_wo
    dd = float((w * d * d).sum())
    if not (dd > 0 and np.isfinite(dd)):
        return 0.0
    a = float((w * d * r).sum())
    kappa = max(float(np.mean([float((w * d * (e - hfloor.bias)).sum()) ** 2 / dd for e in hfloor.e])), 1.0)
    return math.copysign(a * a / (kappa * dd), a)


def heldout_window_need(
    model: mujoco.MjModel, heldout: list[Recording], terms: list, sq: float, sv: float, nthread: int = 2
) -> dict[str, float]:
    """Per named term, how much the held-out open-loop windows (:data:`HELD_WINDOW_S`) need it.

    The drop of the whitened window sum of squares (:class:`dogbo.diagnose.multistep.Windows`,
    whitened at all ``terms``) when the term is added to the others at its fitted value: positive
    when the held-out dynamics need it, negative in expectation for a term they do not need (a
    fixed change adds its own square to the residual)."""
    out = {}
    hw = ms_mod.Windows(model, heldout, sq, sv, nthread=nthread, window_s=HELD_WINDOW_S)
    if hw.n == 0:  # held-out recordings too short for one window past the unfitted start: no verdict
        hw.close()
        return {f"{c.kind}:{c.target}": math.inf for c, _ in terms}
    try:
        hw.whiten(terms)
        full = hw.cost(terms)
        for i, (c, _) in enumerate(terms):
            out[f"{c.kind}:{c.target}"] = float(hw.cost(terms[:i] + terms[i + 1 :]) - full)
    finally:
        hw.close()
    return out


def contact_phases_like(engine: OneStep, phases: list[str]) -> tuple[np.ndarray, list[str]]:
    """Contact phases of ``engine``'s samples coded with the training set's phase names."""
    codes, names = contact_phases(engine.model, engine.qpos)
    lookup = {
        n: (phases.index(n) if n in phases else (phases.index("other") if "other" in phases else 0)) for n in names
    }
    return np.array([lookup[names[c]] for c in codes], np.int64), phases


def write_corrected(model_path: str | os.PathLike, effects: list[dict], timestep: float, out: Path) -> Path:
    """Write the nominal MJCF with ``effects`` applied (and the recording-matched timestep), atomically."""
    spec = mujoco.MjSpec.from_file(str(model_path))
    model = spec.compile()
    for e in effects:
        apply_effect(spec, model, e.get("physics", e["kind"]), e["target"], e["value"])
    spec.option.timestep = timestep
    spec.compile()
    _write_atomic(out, spec.to_xml())
    return out


def diagnose(
    model_path: str | os.PathLike,
    recordings: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    heldout: Sequence[str | os.PathLike] | None = None,
    noise_qpos: float | None = None,
    noise_qvel: float | None = None,
    nthread: int = 2,
    report: bool = True,
    progress: Callable[[str], None] | None = None,
    extra_terms: Sequence[str] = (),
    refit: str = "one_step",
    window_test: bool = True,
    budget_s: float | None = None,
) -> dict:
    """Diagnose ``model_path`` against recording files; write ``out_dir/diagnosis.json`` and the rest.

    ``extra_terms``: opt-in candidate kinds added to the library (``contact_offset``).
    ``refit``: ``one_step`` or ``multistep``; ``window_test``; ``budget_s``: seconds for the whole
    diagnosis, the search stopped gracefully where they run out (see :func:`diagnose_recordings`).

    Everything is written to a temporary directory beside ``out_dir`` and moved into place at the
    end, so an interrupted run leaves nothing half-written.
    """
    check_budget(budget_s)
    model_path = Path(model_path)
    if not model_path.exists():
        raise FileNotFoundError(f"{model_path}: no such model file")
    try:
        nominal = mujoco.MjModel.from_xml_path(str(model_path))
    except Exception as err:  # noqa: BLE001
        raise ValueError(f"{model_path}: MuJoCo cannot load this model ({err})") from err
    if (noise_qpos is None) != (noise_qvel is None):
        raise ValueError("give both --noise-qpos and --noise-qvel, or neither (then both are estimated)")
    for name, val in (("noise_qpos", noise_qpos), ("noise_qvel", noise_qvel)):
        if val is not None and not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive number; got {val}")
    recs = load_recordings(recordings, nominal)
    if heldout:
        train, held = recs, load_recordings(heldout, nominal)
        if abs(held[0].dt - train[0].dt) > 1e-3 * train[0].dt:
            raise ValueError(
                f"held-out recordings have step {held[0].dt:.6g} s; training recordings {train[0].dt:.6g} s"
            )
    else:
        train, held = split_by_trajectory(recs)
    diagnosis, extras = diagnose_recordings(
        model_path,
        train,
        held,
        noise_qpos,
        noise_qvel,
        nthread,
        progress,
        extra_terms=extra_terms,
        refit=refit,
        window_test=window_test,
        budget_s=budget_s,
    )
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}."))
    try:
        corrected = write_corrected(
            model_path, diagnosis["effects"], diagnosis["model"]["timestep_s"], tmp / "corrected_model.xml"
        )
        diagnosis["corrected_model"] = corrected.name
        if report:
            write_report(tmp, diagnosis, extras)
        _write_atomic(tmp / "diagnosis.json", json.dumps(diagnosis, indent=2, default=float))
        if out_dir.exists():
            # only an earlier diagnosis is replaced; any other content is left alone
            ours = {"diagnosis.json", "corrected_model.xml", "report.md", "residuals.png", "overlay.png"}
            items = list(out_dir.iterdir())
            if items and (
                "diagnosis.json" not in {p.name for p in items}
                or any(p.name not in ours or not p.is_file() for p in items)
            ):
                raise FileExistsError(
                    f"{out_dir} exists and holds other files than an earlier diagnosis; choose an empty or new --out"
                )
            for p in items:
                p.unlink()
            out_dir.rmdir()
        os.replace(tmp, out_dir)
    except BaseException:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return diagnosis
