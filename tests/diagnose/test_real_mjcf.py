"""`dogbo diagnose` on MJCF nobody tuned it on: unnamed elements, default classes, springs, odd timesteps.

The model below is written the way public MJCF often is: its floating base's joints, its bodies,
its geoms, one ankle and all its actuators have no names; a default class sets damping and
armature; one ankle has a spring (``stiffness``/``springref``); its 3 ms timestep does not divide
the 2 ms recording step.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from dogbo.diagnose import candidates as C
from dogbo.diagnose import diagnose, diagnose_recordings, twins, write_recording
from dogbo.diagnose.fit import Budget, Fitter, Term
from dogbo.diagnose.model_modifier import apply_effect
from dogbo.diagnose.names import index, label
from dogbo.diagnose.noise import calibrate_floor, estimate_noise, estimate_qvel_noise, qvel_noise
from dogbo.diagnose.pipeline import HELD_SHARE, heldout_need, heldout_window_need, theta_of
from dogbo.diagnose.residual import OneStep, matched_model

REC_DT = 0.002
SIGMA_QVEL = 5e-3  # below the benchmark's 1e-2: position noise then dominates most joints' residuals
ANON_XML = """<mujoco model="anon_walker">
  <option timestep="0.003"/>
  <default>
    <joint damping="0.1" armature="0.01" limited="true" type="hinge" axis="0 -1 0"/>
    <geom friction="0.9" contype="1" conaffinity="1"/>
    <motor ctrlrange="-1 1" ctrllimited="true" gear="30"/>
    <default class="root">
      <joint limited="false" damping="0" armature="0"/>
    </default>
  </default>
  <worldbody>
    <geom type="plane" size="50 1 .1"/>
    <body pos="0 0 1.25">
      <joint class="root" type="slide" axis="0 0 1"/>
      <joint class="root" type="slide" axis="1 0 0"/>
      <joint class="root" type="hinge" axis="0 -1 0"/>
      <geom type="capsule" fromto="0 0 0.3 0 0 -0.1" size="0.07"/>
      <body pos="0 -0.05 -0.1">
        <joint name="right_hip" range="-20 100"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.45" size="0.05"/>
        <body pos="0 0 -0.45">
          <joint name="right_knee" range="-150 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.04"/>
          <body pos="0 0 -0.5">
            <joint name="right_ankle" range="-45 45" stiffness="2" springref="5"/>
            <geom type="capsule" fromto="-0.05 0 0 0.15 0 0" size="0.04"/>
          </body>
        </body>
      </body>
      <body pos="0 0.05 -0.1">
        <joint name="left_hip" range="-20 100"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.45" size="0.05"/>
        <body pos="0 0 -0.45">
          <joint name="left_knee" range="-150 0"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.04"/>
          <body pos="0 0 -0.5">
            <joint range="-45 45"/>
            <geom type="capsule" fromto="-0.05 0 0 0.15 0 0" size="0.04"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="right_hip"/>
    <motor joint="right_knee"/>
    <motor joint="right_ankle" gear="10"/>
    <motor joint="left_hip"/>
    <motor joint="left_knee"/>
  </actuator>
</mujoco>
"""
KNEE_ACT = "actuator #1 (joint right_knee)"


@pytest.fixture(scope="module")
def anon(tmp_path_factory) -> tuple[Path, mujoco.MjModel]:
    path = tmp_path_factory.mktemp("anon") / "anon.xml"
    path.write_text(ANON_XML)
    return path, mujoco.MjModel.from_xml_path(str(path))


def _recs(xml, nominal, hidden, n, duration, seed=0, sv=SIGMA_QVEL):
    m, _, _ = matched_model(nominal, REC_DT)
    tw = twins.build_twin(str(xml), nominal, hidden, float(m.opt.timestep))
    rng = np.random.default_rng(seed)
    return [
        twins.record(
            tw,
            twins.pd_gait(nominal, 10 * seed + i),
            nominal.qpos0,
            np.zeros(nominal.nv),
            duration,
            REC_DT,
            rng,
            sigma_qpos=1e-4,
            sigma_qvel=sv,
            name=f"r{i}",
        )
        for i in range(n)
    ]


def test_unnamed_elements_are_labelled_and_resolved(anon):
    _, model = anon
    assert label(model, "actuator", 1) == KNEE_ACT
    assert label(model, "joint", 0) == "joint #0 (slide of body #1 (child of world))"
    assert label(model, "body", 4) == "body #4 (joint right_ankle)"
    assert label(model, "geom", 0) == "geom #0 (on world)"
    for kind, n in (("joint", model.njnt), ("body", model.nbody), ("geom", model.ngeom), ("actuator", model.nu)):
        assert [index(model, kind, label(model, kind, i)) for i in range(n)] == list(range(n))
    assert index(model, "actuator", "actuator #3") == 3 and index(model, "geom", "geom:0") == 0
    with pytest.raises(ValueError, match="no actuator named 'actuator0'.*'actuator #<index>'"):
        index(model, "actuator", "actuator0")
    with pytest.raises(ValueError, match="no body named 'body #99"):
        index(model, "body", "body #99")
    lib = C.library(model, np.tile(model.qpos0, (3, 1)), np.ones((3, model.nv)), REC_DT)
    targets = {(c.kind, c.target) for c in lib}
    assert ("actuator_gain", KNEE_ACT) in targets and ("damping", label(model, "joint", 8)) in targets
    assert not any(c.target.startswith(("joint #0", "joint #1", "joint #2")) for c in lib)  # the base


@pytest.mark.parametrize(
    "kind, target, value",
    [
        ("actuator_gain", KNEE_ACT, 0.8),
        ("actuator_lag", "actuator #4 (joint left_knee)", 0.01),
        ("mass", "body #4 (joint right_ankle)", 0.9),
        ("frictionloss", "joint #8", 0.4),
        ("damping", "all", 0.5),
        ("armature", "right_knee", 0.05),
        ("ground_friction", "geom #0 (on world)", 0.5),
    ],
)
def test_spec_edits_match_model_edits_by_index(anon, kind, target, value):
    path, nominal = anon
    spec = mujoco.MjSpec.from_file(str(path))
    apply_effect(spec, nominal, kind, target, value)
    compiled = spec.compile()
    lib = C.library(nominal, np.tile(nominal.qpos0, (3, 1)), np.ones((3, nominal.nv)), REC_DT)
    full = label(nominal, "joint", 8) if target == "joint #8" else target
    edited, timing = C.apply(nominal, [theta_of(lib, {"kind": kind, "target": full, "value": value}, REC_DT)])
    for field in (
        "dof_frictionloss",
        "dof_damping",
        "dof_armature",
        "body_mass",
        "body_inertia",
        "actuator_gear",
        "geom_friction",
        "jnt_stiffness",
    ):
        np.testing.assert_allclose(
            getattr(compiled, field), getattr(edited, field), rtol=1e-9, atol=1e-12, err_msg=field
        )
    if kind == "actuator_lag":
        assert compiled.actuator_dynprm[4, 0] == pytest.approx(timing.lag_s[4]) == pytest.approx(0.01)


def test_backlash_twin_of_an_unnamed_joint_keeps_the_nominal_dofs(anon):
    path, nominal = anon
    tw = twins.build_twin(str(path), nominal, twins.Hidden("backlash", label(nominal, "joint", 8), 0.0, 0.02), REC_DT)
    assert tw.model.njnt == nominal.njnt + 1 and len(tw.keep_v) == nominal.nv
    assert [tw.model.jnt_type[tw.model.dof_jntid[v]] for v in tw.keep_v] == list(nominal.jnt_type)


def test_tendon_and_site_actuators():
    model = mujoco.MjModel.from_xml_string("""
    <mujoco><worldbody><body><joint name="a" axis="0 1 0"/><geom type="capsule" size=".1" fromto="0 0 0 0 0 -.5"/>
      <body pos="0 0 -.5"><joint name="b" axis="0 1 0"/><geom type="capsule" size=".1" fromto="0 0 0 0 0 -.5"/>
      <site name="tip" pos="0 0 -.5"/></body></body></worldbody>
      <tendon><fixed name="sum"><joint joint="a" coef="1"/><joint joint="b" coef="1"/></fixed></tendon>
      <actuator><motor tendon="sum"/><motor site="tip" gear="1 0 0 0 0 0"/></actuator></mujoco>""")
    assert label(model, "actuator", 0) == "actuator #0 (tendon sum)"
    assert label(model, "actuator", 1) == "actuator #1 (site tip)"
    lib = C.library(model, np.tile(model.qpos0, (3, 1)), np.ones((3, model.nv)), REC_DT)
    gains = {c.target: c.dofs for c in lib if c.kind == "actuator_gain"}
    assert gains["actuator #0 (tendon sum)"] == (0, 1) and gains["actuator #1 (site tip)"] == ()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_qvel_noise_estimate_holds_with_root_dofs(anon, seed):
    """Undeclared noise, σ_v = 5e-3: the estimate is right, not 0 (the old per-DoF moment match,
    pooled by the median, gave 0.0089, 0.0017 and 0.0131 on these three)."""
    path, nominal = anon
    recs = _recs(path, nominal, twins.Hidden("clean"), n=2, duration=1.5, seed=seed)
    engine = OneStep(nominal, recs, nthread=1)
    sq, _ = estimate_noise(recs, engine.model, engine.substeps)
    assert estimate_qvel_noise(engine, sq) == pytest.approx(SIGMA_QVEL, rel=0.15)
    engine.close()


def test_qvel_noise_standard_error_is_calibrated(anon):
    """The bootstrap standard error of σ_v² says how far the estimate is from the truth: over 12
    clean recording pairs the standardised errors have an RMS near 1 (measured 1.02), none past 4."""
    path, nominal = anon
    t = []
    for seed in range(12):
        recs = _recs(path, nominal, twins.Hidden("clean"), n=2, duration=1.5, seed=seed)
        engine = OneStep(nominal, recs, nthread=1)
        sq, _ = estimate_noise(recs, engine.model, engine.substeps)
        sv, se = qvel_noise(engine, sq)
        engine.close()
        assert 0 < se < 0.5
        t.append(((sv / SIGMA_QVEL) ** 2 - 1.0) / se)
    t = np.asarray(t)
    assert np.abs(t).max() < 4.0
    assert 0.5 < math.sqrt(np.mean(t**2)) < 2.0


def test_qvel_noise_estimate_is_not_zero_on_the_walker():
    """dm_control's walker at σ_v = 5e-3: the old estimate was exactly 0 on this recording pair."""
    from dogbo.diagnose.benchmark import walker_subject

    pytest.importorskip("dm_control")
    xml = walker_subject().xml
    nominal = mujoco.MjModel.from_xml_path(str(xml))
    recs = _recs(xml, nominal, twins.Hidden("clean"), n=2, duration=1.5, seed=1)
    engine = OneStep(nominal, recs, nthread=1)
    assert estimate_qvel_noise(engine, 1e-4) == pytest.approx(SIGMA_QVEL, rel=0.15)
    engine.close()


def _diagnose(path, nominal, hidden, out, duration=2.0):
    recs = _recs(path, nominal, hidden, n=4, duration=duration)
    files = [write_recording(out / "rec" / f"{r.name}.csv", r) for r in recs]
    return diagnose(path, files[:3], out / "diag", heldout=files[3:], nthread=1, report=False)


def test_unnamed_actuator_gain_diagnosed_end_to_end(anon, tmp_path):
    """The crash of issue 23 (``no actuator named 'actuator0'``): named, reported by label, written by index."""
    path, nominal = anon
    dg = _diagnose(path, nominal, twins.Hidden("actuator_gain", KNEE_ACT, 1.0, 0.8), tmp_path)
    assert dg["verdict"] == "named", dg["selection"]["trace"]
    top = dg["effects"][0]
    assert (top["kind"], top["target"]) == ("actuator_gain", KNEE_ACT)
    assert top["value"] == pytest.approx(0.8, rel=0.03)
    assert dg["noise"]["estimated"] and dg["noise"]["qvel"] == pytest.approx(SIGMA_QVEL, rel=0.25)
    assert "not a multiple of the model timestep" in dg["model"]["note"]
    corrected = mujoco.MjModel.from_xml_path(str(tmp_path / "diag" / "corrected_model.xml"))
    assert corrected.opt.timestep == pytest.approx(REC_DT)
    np.testing.assert_allclose(
        corrected.actuator_gear[:, 0], nominal.actuator_gear[:, 0] * [1, top["value"], 1, 1, 1], rtol=1e-5
    )
    np.testing.assert_allclose(corrected.dof_damping, nominal.dof_damping)
    np.testing.assert_allclose(corrected.jnt_stiffness, nominal.jnt_stiffness)


def test_damping_many_times_the_default_is_named(anon, tmp_path, monkeypatch):
    """Knee damping 3 N m s/rad where the default class sets 0.1 (and armature 0.01): named, not
    left unexplained (with the noise estimated near 0 the floor was too low, every fit looked
    incomplete and nothing was named). The verdict is given the held-out excess of the DoF it
    reports (``selection.worst_dof``), measured over the held-out recordings' own floor."""
    import dogbo.diagnose.pipeline as P

    seen = []
    real = P.decide

    def spy(*args):
        seen.append(args)
        return real(*args)

    monkeypatch.setattr(P, "decide", spy)
    path, nominal = anon
    # 3 s: on 2 s recordings the root pitch's floor in flight is off (see docs/diagnosis.md)
    dg = _diagnose(path, nominal, twins.Hidden("damping", "right_knee", 0.1, 3.0), tmp_path, duration=3.0)
    assert dg["verdict"] == "named", dg["selection"]["trace"]
    top = dg["effects"][0]
    assert (top["kind"], top["target"]) == ("damping", "right_knee")
    assert top["nominal"] == pytest.approx(0.1) and top["value"] == pytest.approx(3.0, rel=0.1)
    worst = dg["selection"]["worst_dof"]
    [args] = seen
    assert args[5] == (worst["dof"], worst["excess"], worst["z"])
    assert args[7] == (worst["heldout_excess"], worst["heldout_z"])
    # the knee's damping stands far above the floor held out too
    assert worst["dof"] == "right_knee" and worst["heldout_excess"] > P.FLOOR_Z * worst["heldout_sd"]


class Ticks:
    """A clock that advances one unit per reading: a deadline of ``k`` passes at the k-th checkpoint."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


class Still:
    """A clock that stands until moved."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_each_accepted_term_brings_the_deadline_forward_by_its_finishing_cost():
    clock = Still()
    budget = Budget(10.0, clock=clock, per_term=2.0)
    assert budget.left() == 10.0 and budget.fits(9.0) and not budget.fits(10.0)
    budget.terms = 3  # the joint refit and held-out checks of three terms: 6 s of the 10
    assert budget.left() == 4.0 and not budget.over()
    assert budget.fits(3.5) and not budget.fits(4.5)  # a step expected to outlast the deadline
    clock.t = 4.0
    assert budget.over()
    unlimited = Budget(None, clock=clock, per_term=2.0)
    unlimited.terms = 8
    assert not unlimited.over() and unlimited.fits(1e9)


def test_a_recalibrated_floor_brings_the_deadline_forward_by_its_recalibrations():
    clock = Still()
    budget = Budget(10.0, clock=clock, per_term=2.0, refloor_s=3.0)
    budget.terms = 1
    assert budget.left() == 8.0  # no floor recalibrated yet: the reserve is the term's only
    budget.refloored = True  # a ground term accepted: the finish calibrates the floor again
    assert budget.left() == 5.0 and not budget.fits(5.5)


def test_a_step_is_priced_at_the_longest_of_its_kind_and_a_closed_search_stops():
    clock = Still()
    budget = Budget(20.0, clock=clock, replay_s=0.1, floor_s=1.0)
    assert budget.expect("refit", 4.5) == 4.5  # nothing measured yet: the prior
    budget.record("refit:dissipation", 3.0)
    budget.record("refit:dissipation", 2.0)
    budget.record("refloor", 1.5)
    assert budget.expect("refit:dissipation", 9.0) == 3.0 and budget.expect("refit:actuator", 9.0) == 9.0
    assert budget.expect("refloor", budget.floor_s) == 1.5
    assert budget.left() == 20.0 and budget.fits(19.0)
    budget.closed = True  # a last term was tried unrefit: every checkpoint stops
    assert budget.over() and not budget.fits(0.0)


def _knee_damping_search(anon):
    """One second of a right-knee damping twin: its one-step engine, library and noise floor."""
    path, nominal = anon
    recs = _recs(path, nominal, twins.Hidden("damping", "right_knee", 0.1, 3.0), n=1, duration=1.0)
    engine = OneStep(nominal, recs, nthread=1)
    phase, phases = engine.phases()
    floor = calibrate_floor(engine, phase, len(phases), 1e-4, 5e-3, replicates=4)
    return engine, C.library(engine.model, engine.qpos, engine.qvel, REC_DT), floor


def test_a_refit_counts_its_native_fits(anon):
    """A joint's dissipation refit fits its Coulomb, viscous and quadratic rivals (3); an all-joint
    damping also refits its best member's (6); a mass, one; an actuator term gain, delay and lag."""
    engine, cands, floor = _knee_damping_search(anon)
    fitter = Fitter(engine, cands, floor)
    engine.close()
    by = {(c.kind, c.target): c for c in cands}
    assert fitter._refit_fits([], by[("damping", "right_knee")]) == 3
    assert fitter._refit_fits([(by[("frictionloss", "right_knee")], 0.1)], by[("damping", "right_knee")]) == 2
    assert fitter._refit_fits([], by[("damping", "all")]) == 6
    assert fitter._refit_fits([], next(c for c in cands if c.kind == "mass" and not c.group)) == 1
    assert fitter._refit_fits([], next(c for c in cands if c.kind == "actuator_gain" and not c.group)) == 3


@pytest.mark.parametrize(("budget_s", "refit"), [(20.0, False), (30.0, True)])
def test_a_front_runner_whose_refit_would_outlast_the_deadline_is_kept_at_its_screened_value(anon, budget_s, refit):
    """The first front runner's refit (a knee damping: three native fits) is priced at three times
    REFIT_PRIOR_REPLAYS replays (27 s). With 30 s left it runs (6 s here) and the search goes on;
    with 20 s it is not started: the term is tried at its screened value, kept because it fits
    better, and nothing starts after it."""
    from dogbo.diagnose.fit import REFIT_PRIOR_REPLAYS

    engine, cands, floor = _knee_damping_search(anon)
    clock = Still()  # only refits take time
    fitter = Fitter(engine, cands, floor, budget=Budget(budget_s, clock=clock, replay_s=0.2))
    assert REFIT_PRIOR_REPLAYS * 0.2 == 9.0
    refine = fitter.refine

    def slow_refine(*args):
        clock.t += 6.0
        return refine(*args)

    fitter.refine = slow_refine
    sel = fitter.select()
    engine.close()
    budget = fitter.budget
    assert [(t.cand.kind, t.cand.target) for t in sel.terms] == [("damping", "right_knee")]
    assert sel.trace[0]["accepted"] and sel.trace[0].get("refit_skipped", False) is not refit
    assert clock.t <= budget_s, (clock.t, budget.skipped)
    if refit:
        assert budget.costs["refit:dissipation"] >= 6.0 and budget.costs["refit_per_fit"] >= 2.0
        assert not budget.closed
        assert not any("screened value" in s for s in budget.skipped)
    else:
        assert clock.t == 0.0 and budget.closed
        assert "tried at its screened value; nothing later was started" in budget.skipped[0], budget.skipped
        assert budget.skipped[1:] == ["screen 2 and any later term (1 accepted by then)"]


@pytest.mark.parametrize("bad", [-1.0, 0.0, float("nan"), float("inf")])
def test_a_bad_budget_is_refused(anon, tmp_path, bad):
    path, _ = anon
    with pytest.raises(ValueError, match="budget_s must be a positive number of seconds"):
        diagnose(path, [tmp_path / "none.csv"], tmp_path / "out", budget_s=bad)
    with pytest.raises(ValueError, match="budget_s must be a positive number of seconds"):
        diagnose_recordings(path, [], [], budget_s=bad)


def test_the_screen_stops_at_the_deadline_and_says_so(anon):
    """A deadline passing inside the first screen leaves the rest of the library unscreened, named,
    and no later screen runs."""
    engine, cands, floor = _knee_damping_search(anon)
    clock = Ticks()
    budget = Budget(10.0, clock=clock)  # the deadline passes at the 10th reading
    sel = Fitter(engine, cands, floor, budget=budget).select()
    engine.close()
    assert budget.hit
    assert any(f"of {len(cands)} candidates not screened" in s for s in budget.skipped), budget.skipped
    screened = int(budget.skipped[0].split(": ")[1].split(" of ")[0])
    assert 0 < screened < len(cands)
    # past the deadline one front runner above the bar may still be refit, nothing after it
    graced = [s for s in budget.skipped if "tried at its screened value" in s]
    assert len(sel.terms) <= len(graced) <= 1, (sel.terms, budget.skipped)
    assert any(
        "screen 2 and any later term" in s or "the refit of screen 1's best" in s or "window test of screen 1" in s
        for s in budget.skipped
    )
    assert len(sel.trace) == 1


def test_a_short_budget_finishes_with_a_report_of_what_was_skipped(anon, tmp_path):
    """The same recordings with and without a budget too short for any search: the budgeted run is
    quicker, still writes the held-out evidence and the corrected model, and its report lists what
    it skipped."""
    path, nominal = anon
    recs = _recs(path, nominal, twins.Hidden("damping", "right_knee", 0.1, 3.0), n=4, duration=2.0)
    files = [write_recording(tmp_path / f"{r.name}.csv", r) for r in recs]
    full = diagnose(path, files[:3], tmp_path / "full", heldout=files[3:], nthread=1, report=False)
    assert not full["budget"]["hit"] and full["budget"]["budget_s"] is None
    assert full["budget"]["search_slack_s"] is None  # no deadline
    steps = full["selection"]["trace"]
    assert steps and all(s["seconds"] >= 0 for s in steps) and sum(s["seconds"] for s in steps) < full["seconds"]
    cut = diagnose(path, files[:3], tmp_path / "cut", heldout=files[3:], nthread=1, budget_s=1e-3)
    assert cut["budget"]["skipped"] == ["screen 1 and any later term (0 accepted by then)"]
    assert cut["budget"]["hit"] and not cut["effects"]
    assert cut["budget"]["search_slack_s"] < 0  # the deadline had passed before the first screen
    assert cut["seconds"] < full["seconds"]
    assert cut["fit"]["heldout_one_step_nrmse"]["before"] > 0
    report = (tmp_path / "cut" / "report.md").read_text()
    assert "## Search budget" in report and cut["budget"]["skipped"][0] in report
    m, _, _ = matched_model(nominal, REC_DT)
    corrected = mujoco.MjModel.from_xml_path(str(tmp_path / "cut" / "corrected_model.xml"))
    assert corrected.nv == m.nv and np.isfinite(corrected.dof_damping).all()


# -- confidence: a secondary term the held-out data do not need ------------------------------------


def test_heldout_need_tells_a_needed_term_from_one_fitted_to_noise(anon):
    """A true knee damping and a hip armature the twin does not have, both applied: the held-out
    data need the damping (evidence in the thousands) and not the armature (a fraction of the
    share a secondary term must reach to stay confident)."""
    path, nominal = anon
    hidden = twins.Hidden("damping", "right_knee", 0.1, 1.0)
    held = OneStep(nominal, _recs(path, nominal, hidden, n=1, duration=3.0, seed=4), nthread=1)
    phase, phases = held.phases()
    hfloor = calibrate_floor(held, phase, len(phases), 1e-4, SIGMA_QVEL, seed=1)
    lib = C.library(held.model, held.qpos, held.qvel, REC_DT)
    damping = next(c for c in lib if (c.kind, c.target) == ("damping", "right_knee"))
    armature = next(c for c in lib if (c.kind, c.target) == ("armature", "left_hip"))
    terms = [(damping, 0.9), (armature, 0.05 * armature.step / 0.02)]  # +5 % of the hip's inertia
    need = [heldout_need(held, hfloor, terms, i) for i in range(2)]
    held.close()
    assert need[0] > 1000, need
    assert need[1] < HELD_SHARE * need[0], need


def test_heldout_windows_refute_a_term_the_dynamics_do_not_need(anon):
    """The same pair on the held-out open-loop windows (0.1 s): the true damping lowers the whitened
    window sum of squares by thousands, the armature the twin does not have raises it."""
    path, nominal = anon
    hidden = twins.Hidden("damping", "right_knee", 0.1, 1.0)
    recs = _recs(path, nominal, hidden, n=1, duration=3.0, seed=4)
    m, _, _ = matched_model(nominal, REC_DT)
    engine = OneStep(nominal, recs, nthread=1)
    lib = C.library(engine.model, engine.qpos, engine.qvel, REC_DT)
    engine.close()
    damping = next(c for c in lib if (c.kind, c.target) == ("damping", "right_knee"))
    armature = next(c for c in lib if (c.kind, c.target) == ("armature", "left_hip"))
    terms = [(damping, 0.9), (armature, 0.05 * armature.step / 0.02)]
    need = heldout_window_need(m, recs, terms, 1e-4, SIGMA_QVEL, nthread=1)
    assert need["damping:right_knee"] > 1000, need
    assert need["armature:left_hip"] < 0, need


def test_backlash_twin_of_a_joint_without_armature_can_be_stepped(tmp_path):
    """A play hinge beside a joint without armature (the acrobot's shoulder) made the mass matrix
    singular: the twin's recordings ran off to 1e27 rad/s. It gets a rotor inertia of its own."""
    path = tmp_path / "pendulum.xml"
    path.write_text("""<mujoco><option timestep="0.002"/><worldbody>
      <body pos="0 0 2"><joint name="shoulder" type="hinge" axis="0 1 0" damping="0.05"/>
        <geom type="capsule" fromto="0 0 0 0 0 -1" size="0.05" mass="1"/>
        <body pos="0 0 -1"><joint name="elbow" type="hinge" axis="0 1 0" damping="0.05" range="-90 90"/>
          <geom type="capsule" fromto="0 0 0 0 0 -1" size="0.05" mass="1"/></body></body>
    </worldbody><actuator><motor joint="elbow" gear="2" ctrlrange="-1 1"/></actuator></mujoco>""")
    model = mujoco.MjModel.from_xml_path(str(path))
    tw = twins.build_twin(str(path), model, twins.Hidden("backlash", "shoulder", 0.0, 0.02), REC_DT)
    rec = twins.record(
        tw, twins.pd_gait(model, 0), model.qpos0, np.zeros(model.nv), 1.0, REC_DT, np.random.default_rng(0)
    )
    assert len(rec.time) == 501 and np.abs(rec.qvel).max() < 50


def test_a_window_test_stops_before_a_front_runner_that_would_outlast_the_deadline():
    """The first front runner of a window test is priced at WINDOW_TRIAL_REPLAYS replays, later
    ones at the seconds per front runner measured so far; the test starts only if its first front
    runner should end in time and stops before one that would not, listing those it skipped."""
    from types import SimpleNamespace

    from dogbo.diagnose.fit import WINDOW_TRIAL_REPLAYS, Fitter

    clock = Still()
    calls = []

    def confirm(accepted, trials, stop=None):
        out = []
        for i, _ in enumerate(trials):
            if out and stop is not None and stop():
                out += [None] * (len(trials) - i)
                break
            clock.t += 3.0  # 3 s per front runner
            out.append((0.0, 0.0, 0.0, 0.0))
        calls.append(sum(r is not None for r in out))
        return out

    f = Fitter.__new__(Fitter)  # only the window test's own state: no engine needed
    f.budget = Budget(30.0, clock=clock, replay_s=0.1)
    f.confirm, f.window_screen, f.progress, f._window_trial_s = confirm, None, None, None
    scores = [(50.0, 0.1, SimpleNamespace(kind="mass", target=f"b{i}")) for i in range(3)]
    assert WINDOW_TRIAL_REPLAYS * 0.1 < 30.0  # the prior lets the first one start
    assert f._window_test([], scores, {}) is None and calls == [3]  # ran: 9 s, nothing passed
    assert f._window_trial_s == pytest.approx(3.0)
    clock.t = 24.0  # 6 s left: the first front runner (3 s) runs, the second would end at the deadline
    assert f._window_test([], scores, {}) is None and calls == [3, 1]
    assert "the window test of 2 of 3 front runner(s): mass:b1, mass:b2" in f.budget.skipped
    clock.t = 27.5  # 2.5 s left: not even the first
    assert f._window_test([], scores, {}) is None and calls == [3, 1]
    assert any("the window test of 3 front runner(s) (expected 3 s for the first)" in s for s in f.budget.skipped)


@pytest.mark.parametrize("start", [0.0, 20.0, 25.0])
def test_a_window_rival_test_priced_out_takes_the_runner_ups_own_gain(start):
    """The rival test (the runner-up refit beside the winner) is priced at one front runner's window
    fit; when it would not end in time the runner-up's gain without the winner stands in, so the
    winner is still named, with the confidence that comparison allows; the window screen starts
    only if a front runner's test can follow it."""
    from types import SimpleNamespace

    from dogbo.diagnose.fit import WINDOW_ACCEPT

    clock = Still()
    gains = {"b0": 900.0, "b1": 500.0, "b2": 100.0}
    beside = []

    def confirm(accepted, trials, stop=None):
        out = []
        for i, (c, _) in enumerate(trials):
            if out and stop is not None and stop():
                out += [None] * (len(trials) - i)
                break
            clock.t += 3.0  # 3 s per front runner
            if accepted:
                beside.append(c.target)
            out.append((50.0 if accepted else gains[c.target], 0.1, 0.05, 0.15))
        return out

    screened = []

    def window_screen(accepted, steps, stop=None):
        screened.append(len(steps))
        return [(0.0, 0.0, math.nan) for _ in steps]  # nothing more to test

    f = Fitter.__new__(Fitter)  # only the window test's own state: no engine needed
    f.budget = Budget(30.0, clock=clock, replay_s=0.1)  # deadline at t = 30 s
    clock.t = start
    f.confirm, f.window_screen, f.progress, f._window_trial_s = confirm, window_screen, None, 3.0
    f.cands = []
    mass = dict(kind="mass", group=False, index=(0,), step=0.01)
    scores = [(50.0, 0.1, SimpleNamespace(target=t, **mass)) for t in gains]
    scores.append((10.0, 0.1, SimpleNamespace(target="b3", **mass)))  # below the prescreen: screened
    f._secant_at = lambda c, th: 1.0
    assert min(gains["b0"], gains["b1"]) > WINDOW_ACCEPT
    step: dict = {}
    cand, _, gain, rival, _, _ = f._window_test([], scores, step)
    assert (cand.target, gain) == ("b0", 900.0)
    if start == 0.0:  # time for everything: the runner-up is refit beside the winner
        assert screened == [1] and beside == ["b1"] and rival == 50.0
        assert step["window_rival_term"] == "mass:b1" and "window_rival_unrefit" not in step
        assert not f.budget.skipped
    elif start == 20.0:  # 10 s left: the screen and three front runners fit (9 s), the rival test does not
        assert screened == [1] and beside == [] and rival == 500.0
        assert step["window_rival_term"] == "mass:b1" and step["window_rival_unrefit"] is True
        assert any("the window rival test of mass:b0" in s for s in f.budget.skipped)
    else:  # 5 s left: no window screen (it must leave a front runner's test 3 s); one front runner
        assert screened == [] and "the window screen of the library" in f.budget.skipped
        assert beside == [] and "window_tests" in step and list(step["window_tests"]) == ["mass:b0"]


@pytest.mark.parametrize("left", [20.0, 8.0])
def test_a_drop_one_test_is_priced_with_the_window_refit_of_the_other_terms(left):
    """Before a drop-one test the windows refit the other accepted terms (``prepare``): that is
    priced per term (a front runner's window fit each, then as measured), so a test whose refit
    would outlast the deadline is skipped and said so instead of started; a ready one is timed."""
    from types import SimpleNamespace

    clock = Still()
    prepared, tested = [], []

    def prepare(terms):
        clock.t += 2.0 * len(terms)  # 2 s per term refit on the windows
        prepared.append([c.target for c, _ in terms])

    def confirm(accepted, trials, stop=None):
        clock.t += 1.0
        tested.append([c.target for c, _ in trials])
        return [(5000.0, 0.2, 0.1, 0.3)]

    f = Fitter.__new__(Fitter)  # only the drop-one test's own state: no engine needed
    f.budget = Budget(30.0, clock=clock, replay_s=0.1)
    clock.t = 30.0 - left
    f.confirm, f.prepare, f.progress, f._window_trial_s = confirm, prepare, None, 1.0
    f.refloor, f.held = None, {}
    terms = [SimpleNamespace(kind="mass", target=t) for t in ("a", "b", "c")]
    accepted = [(c, 0.1) for c in terms]
    f.window_keys = [("mass", "a")]
    if left == 8.0:  # a window refit measured earlier at 5 s a term: 2 x 5 s + 1 s does not fit in 8 s
        f.budget.record("window_ready_per_term", 5.0)
    f._prune(accepted, step := {})
    if left == 20.0:  # priced at the prior, 2 terms x 1 s + 1 s: runs, and is timed (2 s a term)
        assert prepared == [["b", "c"]] and tested == [["a"]] and step["window_drop_one"] == {"mass:a": 5000.0}
        assert f.budget.costs["window_ready_per_term"] == pytest.approx(2.0)
    else:  # the trial alone (1 s) would fit: priced as one trial, this test would have started
        assert prepared == [] and tested == [] and "window_drop_one" not in step
        assert "the drop-one window test of mass:a" in f.budget.skipped


@pytest.mark.parametrize(("group_gain", "named"), [(637.0, "elbow"), (1500.0, "all")])
def test_a_window_accepted_group_yields_to_its_member_unless_it_gains_a_window_bar_more(group_gain, named):
    """The window test's group-member rule: an all-joint term accepted on the windows is named as
    its best single member (the one with the highest one-step evidence) unless the group gains more
    than WINDOW_ACCEPT beyond it; the member's window fit (value, interval) is what is reported."""
    from types import SimpleNamespace

    from dogbo.diagnose.fit import WINDOW_ACCEPT

    group = SimpleNamespace(kind="damping", target="all", group=True, index=(0, 1))
    elbow = SimpleNamespace(kind="damping", target="elbow", group=False, index=(1,))
    shoulder = SimpleNamespace(kind="damping", target="shoulder", group=False, index=(0,))
    fits = {"all": (group_gain, 0.2, 0.1, 0.3), "elbow": (636.0, 0.3, 0.25, 0.35), "shoulder": (405.0, 0.1, 0.0, 0.2)}
    calls = []

    def confirm(accepted, trials, stop=None):
        calls.append([c.target for c, _ in trials])
        return [
            fits[c.target] if not accepted or c.target != accepted[-1][0].target else (1.1, 0.0, 0.0, 0.0)
            for c, _ in trials
        ]

    f = Fitter.__new__(Fitter)  # only the window test's own state: no engine needed
    f.budget = Budget(None)
    f.confirm, f.window_screen, f.progress, f._window_trial_s = confirm, None, None, None
    f.cands = []  # no dissipation rivals of another kind on the same joint
    scores = [(60.0, 0.2, group), (55.0, 0.3, elbow), (40.0, 0.1, shoulder)]
    assert WINDOW_ACCEPT < 636.0
    step: dict = {}
    cand, theta, gain, rival, lo, hi = f._window_test([], scores, step)
    assert cand.target == named
    assert step["window_parsimony"] == {"member": "damping:elbow", "member_gain": 636.0}
    assert (theta, gain, lo, hi) == ((0.3, 636.0, 0.25, 0.35) if named == "elbow" else (0.2, group_gain, 0.1, 0.3))
    assert calls[0] == ["all", "elbow", "shoulder"]  # the member was a front runner: not refit again
    assert step["window_rival_term"] != f"damping:{named}"  # the rival is another term


@pytest.mark.parametrize("block, boots", [(0, 200), (100, 1)])
def test_qvel_noise_refuses_an_empty_bootstrap(block, boots):
    with pytest.raises(ValueError, match="block >= 1 samples and boots >= 2"):
        qvel_noise(None, 1e-4, block=block, boots=boots)


def test_a_survivor_of_the_heldout_need_is_refit_alone_within_the_budget(anon):
    """The terms the held-out need keeps were fitted beside the ones it dropped (a compensating
    pair); alone they are refit (``pipeline._refit_survivors``): a knee damping left at half its
    value moves to the truth, and where the refit and the rest of the finish would outlast the
    budget it is skipped, said, and the value stands."""
    import dogbo.diagnose.pipeline as P

    engine, cands, floor = _knee_damping_search(anon)
    try:
        knee = next(c for c in cands if (c.kind, c.target) == ("damping", "right_knee"))
        half = 1.5 - knee.nominal  # 1.5 N m s/rad where the twin has 3.0
        fitter = Fitter(engine, cands, floor)
        term = Term(knee, half, evidence=1e4, share=1.0)
        refit = P._refit_survivors(fitter, [term], 2, Budget(None), math.inf, 0.0, 0.1, lambda _m: None)
        h = float(engine.model.opt.timestep)
        assert refit == {"damping:right_knee": [1.5, knee.value(term.theta, h)]}
        assert knee.value(term.theta, h) == pytest.approx(3.0, rel=0.1)
        assert term.lo < term.theta < term.hi
        # the search's joint refit of 4 terms took 2 s: one term's, 1 s, and 0.5 s after it do not
        # fit in 1.4 s (they would in 1.6 s)
        budget = Budget(None)
        budget.record("joint_refit", 2.0)
        late = Term(knee, half, evidence=1e4, share=1.0)
        skipped = P._refit_survivors(fitter, [late], 4, budget, 1.4, 0.5, 0.1, lambda _m: None)
        assert late.theta == half and "1.0 s and 0.5 s after it, 1.4 s left" in skipped["skipped"]
        kept = P._refit_survivors(fitter, [late], 4, budget, 1.6, 0.5, 0.1, lambda _m: None)
        assert kept["damping:right_knee"][1] == pytest.approx(3.0, rel=0.1)
    finally:
        engine.close()
    assert budget.skipped and "held-out data need" in budget.skipped[0]


def test_the_report_states_the_survivors_refit_or_why_it_was_skipped():
    from dogbo.diagnose.report import survivors_line

    assert survivors_line(None) == ""
    ran = survivors_line({"ground_damping:geom #0 (on world)": [1.7139, 0.34568]})
    assert ran.endswith("ground_damping:geom #0 (on world) 1.714 -> 0.3457.")
    skipped = survivors_line({"skipped": "expected 1.0 s and 0.5 s after it, 1.4 s left"})
    assert "skipped" in skipped and "1.4 s left" in skipped
