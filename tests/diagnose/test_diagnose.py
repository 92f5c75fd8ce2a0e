"""Mismatch diagnosis: recordings, teacher forcing, timing emulation, noise, the library, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pandas as pd
import pytest

from dogbo.diagnose import candidates as C
from dogbo.diagnose import scoring, twins
from dogbo.diagnose.model_modifier import apply_effect
from dogbo.diagnose.noise import calibrate_floor, estimate_noise
from dogbo.diagnose.pipeline import theta_of
from dogbo.diagnose.recordings import Recording, RecordingError, load_recording, write_recording
from dogbo.diagnose.residual import OneStep, matched_model

REC_DT = 0.002


@pytest.fixture(scope="module")
def walker_xml() -> Path:
    from dogbo.diagnose.benchmark import walker_subject

    pytest.importorskip("dm_control")
    return walker_subject().xml


@pytest.fixture(scope="module")
def walker(walker_xml):
    nominal = mujoco.MjModel.from_xml_path(str(walker_xml))
    m, k, _ = matched_model(nominal, REC_DT)
    return nominal, m


def _recs(xml, nominal, hidden, n=2, duration=2.0, sq=0.0, sv=0.0, seed=0):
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
            sigma_qpos=sq,
            sigma_qvel=sv,
            name=f"r{i}",
        )
        for i in range(n)
    ]


# -- recordings --------------------------------------------------------------------------------
def _frame(model, n=100, dt=0.002):
    rec = Recording("x", np.arange(n) * dt, np.zeros((n, model.nq)), np.zeros((n, model.nv)), np.zeros((n, model.nu)))
    return rec.to_frame()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f.drop(columns=["qvel_2"]), "missing column(s) qvel_2"),
        (lambda f: f.assign(extra=1.0), "unexpected column(s) extra"),
        (lambda f: f.assign(qpos_0=np.where(np.arange(len(f)) == 7, np.nan, 0.0)), "column qpos_0 has 1 NaN"),
        (lambda f: f.assign(time=np.r_[f.time[:10], f.time[9:-1]]), "not strictly increasing"),
        (lambda f: f.assign(time=np.r_[f.time[:50], f.time[50:] + 0.0005]), "not uniformly sampled"),
        (lambda f: f.iloc[:20], "20 samples"),
        (lambda f: f.assign(ctrl_1="a"), "ctrl_1 is not numeric"),
    ],
)
def test_bad_recordings_are_named(tmp_path, walker, edit, message):
    nominal, _ = walker
    path = tmp_path / "bad.csv"
    edit(_frame(nominal)).to_csv(path, index=False)
    with pytest.raises(RecordingError) as err:
        load_recording(path, nominal)
    assert "bad.csv" in str(err.value) and message in str(err.value)


def test_unreadable_and_wrong_size_recordings(tmp_path, walker):
    nominal, _ = walker
    bad = tmp_path / "junk.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(RecordingError, match="junk.parquet: unreadable parquet"):
        load_recording(bad, nominal)
    (tmp_path / "x.txt").write_text("a")
    with pytest.raises(RecordingError, match="unknown recording format"):
        load_recording(tmp_path / "x.txt", nominal)
    other = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>"
    )
    path = tmp_path / "small.csv"
    _frame(other).to_csv(path, index=False)
    with pytest.raises(RecordingError, match=r"missing column\(s\).*expects time, qpos_0..qpos_8"):
        load_recording(path, nominal)


def test_recording_round_trip(tmp_path, walker):
    nominal, _ = walker
    rec = Recording(
        "r", np.arange(60) * 0.002, np.random.default_rng(0).normal(size=(60, 9)), np.ones((60, 9)), np.zeros((60, 6))
    )
    for suffix in (".csv", ".parquet"):
        back = load_recording(write_recording(tmp_path / f"r{suffix}", rec), nominal)
        np.testing.assert_allclose(back.qpos, rec.qpos, rtol=1e-9)
        assert back.dt == pytest.approx(0.002)


# -- teacher forcing and timing ----------------------------------------------------------------
def test_teacher_forcing_is_exact_on_clean_data(walker_xml, walker):
    nominal, _ = walker
    recs = _recs(walker_xml, nominal, twins.Hidden("clean"))
    engine = OneStep(nominal, recs)
    assert np.abs(engine.residual()).max() < 1e-5  # up to the constraint solver's tolerance (warm start)
    engine.close()


@pytest.mark.parametrize(
    "hidden",
    [
        twins.Hidden("actuator_delay", "left_hip", 0.0, 5 * REC_DT),
        twins.Hidden("actuator_lag", "left_hip", 0.0, 0.012),
        twins.Hidden("actuator_gain", "right_knee", 1.0, 1.2),
        twins.Hidden("damping", "left_knee", 0.1, 1.0),
        twins.Hidden("frictionloss", "right_hip", 0.0, 2.0),
        twins.Hidden("ground_friction", "floor", 0.7, 0.3),
        twins.Hidden("ground_stiffness", "floor", 0.02, 0.05),
    ],
)
def test_library_reproduces_native_twins(walker_xml, walker, hidden):
    """The fit's MjModel edits and timing emulation equal MuJoCo's native delay / filterexact / spec edits."""
    nominal, m = walker
    recs = _recs(walker_xml, nominal, hidden)
    engine = OneStep(nominal, recs)
    lib = C.library(engine.model, engine.qpos, engine.qvel, REC_DT)
    model, timing = C.apply(engine.model, [theta_of(lib, hidden.as_dict(), REC_DT)])
    r0, r1 = engine.residual(), engine.residual(model, timing)
    late = engine.t_index >= 150  # the twin's history starts at rest, the emulation's at its first command
    assert np.abs(r0[late]).max() > 1e-3  # the effect is visible ...
    # ... and reproduced, up to the constraint solver at a few contact events
    assert np.quantile(np.abs(r1[late]).max(1), 0.995) < 1e-6 * np.abs(r0[late]).max()
    assert np.abs(r1[late]).max() < 0.02 * np.abs(r0[late]).max()
    engine.close()


def test_noise_estimate(walker_xml, walker):
    nominal, m = walker
    recs = _recs(walker_xml, nominal, twins.Hidden("clean"), n=2, duration=3.0, sq=2e-4, sv=0.01)
    sq, _ = estimate_noise(recs, m, 1)
    assert sq == pytest.approx(2e-4, rel=0.15)


@pytest.mark.parametrize(
    "kind, target, value",
    [
        ("frictionloss", "right_hip", 1.5),
        ("damping", "all", 0.4),
        ("armature", "left_knee", 0.05),
        ("mass", "left_thigh", 5.0),
        ("actuator_gain", "left_ankle", 0.8),
        ("ground_damping", "floor", 0.5),
    ],
)
def test_spec_edits_match_model_edits(walker_xml, walker, kind, target, value):
    nominal, m = walker
    spec = mujoco.MjSpec.from_file(str(walker_xml))
    apply_effect(spec, nominal, kind, target, value)
    compiled = spec.compile()
    qpos = np.tile(nominal.qpos0, (3, 1))
    lib = C.library(nominal, qpos, np.ones((3, nominal.nv)), REC_DT)
    edited, _ = C.apply(nominal, [theta_of(lib, {"kind": kind, "target": target, "value": value}, REC_DT)])
    for field in (
        "dof_frictionloss",
        "dof_damping",
        "dof_armature",
        "body_mass",
        "body_inertia",
        "actuator_gear",
        "geom_solref",
        "geom_friction",
    ):
        np.testing.assert_allclose(
            getattr(compiled, field), getattr(edited, field), rtol=1e-9, atol=1e-12, err_msg=field
        )


def test_unknown_effect_and_target(walker_xml, walker):
    nominal, _ = walker
    spec = mujoco.MjSpec.from_file(str(walker_xml))
    with pytest.raises(ValueError, match="unknown effect kind 'stiction'"):
        apply_effect(spec, nominal, "stiction", "right_hip", 1.0)
    with pytest.raises(ValueError, match="no joint named 'elbow'"):
        apply_effect(spec, nominal, "damping", "elbow", 1.0)


# -- end to end --------------------------------------------------------------------------------
def _write(recs, folder: Path) -> list[Path]:
    return [write_recording(folder / f"{r.name}.csv", r) for r in recs]


@pytest.mark.parametrize("refit", ["one_step", "multistep"])
def test_cli_names_a_hidden_friction(tmp_path, walker_xml, walker, refit):
    """A friction twin, 3 + 1 recordings of 4 s with noise: named at the right joint, fit improves
    (with either final fit)."""
    from dogbo.apps.cli import main

    nominal, _ = walker
    recs = _recs(
        walker_xml,
        nominal,
        twins.Hidden("frictionloss", "right_hip", 0.0, 3.0),
        n=4,
        duration=4.0,
        sq=1e-4,
        sv=1e-2,
        seed=3,
    )
    files = _write(recs, tmp_path / "rec")
    out = tmp_path / "out"
    assert (
        main(
            [
                "diagnose",
                "--model",
                str(walker_xml),
                "--recordings",
                *map(str, files[:3]),
                "--heldout",
                str(files[3]),
                "--out",
                str(out),
                "--quiet",
                "--refit",
                refit,
            ]
        )
        == 0
    )
    dg = json.loads((out / "diagnosis.json").read_text())
    assert (dg["multistep"] is not None) == (refit == "multistep")
    assert dg["verdict"] in ("named", "named_and_unexplained")
    top = max(dg["effects"], key=lambda e: e["confidence"])
    assert (top["kind"], top["target"]) == ("frictionloss", "right_hip")
    assert top["interval"][0] <= top["value"] <= top["interval"][1]
    assert abs(top["value"] - 3.0) / 3.0 < 0.2
    fit = dg["fit"]["heldout_one_step_nrmse"]
    assert fit["after"] < fit["before"]
    assert set(dg) >= {"verdict", "located", "effects", "unexplained", "fit", "corrected_model"}
    corrected = mujoco.MjModel.from_xml_path(str(out / dg["corrected_model"]))
    assert corrected.dof_frictionloss[nominal.joint("right_hip").dofadr[0]] == pytest.approx(top["value"], rel=1e-5)
    for name in ("report.md", "residuals.png", "overlay.png"):
        assert (out / name).exists()


def test_multistep_refit_recovers_a_damping(walker_xml, walker):
    """Started 30 % low, the window refit moves a knee damping to within 5 % of the truth, lowers
    the window cost, and brackets its value."""
    from dogbo.diagnose.multistep import refit

    nominal, m = walker
    recs = _recs(
        walker_xml,
        nominal,
        twins.Hidden("damping", "right_knee", 0.1, 2.0),
        n=3,
        duration=3.0,
        sq=1e-4,
        sv=1e-2,
        seed=4,
    )
    cand = next(
        c for c in C.library(m, recs[0].qpos, recs[0].qvel, REC_DT) if (c.kind, c.target) == ("damping", "right_knee")
    )
    start = 0.7 * 2.0 - cand.nominal
    fit = refit(m, recs, [(cand, start)], 1e-4, 1e-2, nthread=1)
    value = cand.value(fit.thetas[0], float(m.opt.timestep))
    assert abs(value - 2.0) < 0.05 * 2.0
    assert fit.cost_after < fit.cost_before
    assert fit.lo[0] < fit.thetas[0] < fit.hi[0]
    with pytest.raises(ValueError, match="no terms"):
        refit(m, recs, [], 1e-4, 1e-2)
    with pytest.raises(ValueError, match="sensor noise must be positive"):
        refit(m, recs, [(cand, start)], 0.0, 1e-2)


def test_window_test_compares_nested_fits(walker_xml, walker):
    """A knee damping named 30 % low: the window test refits it on the windows before a trial is
    scored (close to the truth, at a lower cost), so a stand-in at the same knee gains only what
    it adds beyond it, less than it gains with the damping held at its biased value."""
    from dogbo.diagnose.multistep import Windows

    nominal, m = walker
    recs = _recs(
        walker_xml,
        nominal,
        twins.Hidden("damping", "right_knee", 0.1, 2.0),
        n=3,
        duration=3.0,
        sq=1e-4,
        sv=1e-2,
        seed=4,
    )
    cands = C.library(m, recs[0].qpos, recs[0].qvel, REC_DT)
    damp = next(c for c in cands if (c.kind, c.target) == ("damping", "right_knee"))
    quad = next(c for c in cands if (c.kind, c.target) == ("damping_quadratic", "right_knee"))
    biased = [(damp, 0.7 * 2.0 - damp.nominal)]
    win = Windows(m, recs, 1e-4, 1e-2, nthread=1)
    try:
        win.whiten(biased)
        held, cost = win.refit_held(biased)
        assert abs(damp.value(held[0][1], 0.002) - 2.0) < 0.1 and cost < win.cost(biased)
        [(nested, _, _, _)] = win.test(biased, [(quad, quad.step)])
        *_, c1 = win.fit(biased + [(quad, quad.step)], [1], intervals=False)
        assert nested < 0.5 * (win.cost(biased) - c1)
    finally:
        win.close()


def test_window_test_tells_a_small_effect_from_noise(walker_xml, walker):
    """A knee damping of 0.1 -> 0.35 N m s/rad passes the window test by far, and the same term
    tested on clean recordings of the same gaits stays far below the bar."""
    from dogbo.diagnose.fit import WINDOW_ACCEPT
    from dogbo.diagnose.multistep import Windows

    nominal, m = walker
    gains = {}
    for name, hidden in (
        ("damped", twins.Hidden("damping", "right_knee", 0.1, 0.35)),
        ("clean", twins.Hidden("clean")),
    ):
        recs = _recs(walker_xml, nominal, hidden, n=3, duration=3.0, sq=1e-4, sv=1e-2, seed=5)
        cand = next(
            c
            for c in C.library(m, recs[0].qpos, recs[0].qvel, REC_DT)
            if (c.kind, c.target) == ("damping", "right_knee")
        )
        win = Windows(m, recs, 1e-4, 1e-2, nthread=1)
        try:
            [(gain, theta, lo, hi)] = win.test([], [(cand, 0.1)])
        finally:
            win.close()
        gains[name] = gain
        if name == "damped":
            assert lo < theta < hi and abs(cand.value(theta, 0.002) - 0.35) < 0.1
    assert gains["damped"] > 2 * WINDOW_ACCEPT
    assert gains["clean"] < WINDOW_ACCEPT / 4


def test_window_test_refits_dissipation_rivals(walker_xml, walker):
    """Offered only quadratic drag at a knee whose real loss is viscous damping, the window test
    accepts the knee's viscous damping: the dissipation rivals are refit on the windows."""
    from dogbo.diagnose.fit import Fitter
    from dogbo.diagnose.multistep import Windows
    from dogbo.diagnose.noise import calibrate_floor

    nominal, m = walker
    recs = _recs(
        walker_xml,
        nominal,
        twins.Hidden("damping", "right_knee", 0.1, 0.6),
        n=2,
        duration=3.0,
        sq=1e-4,
        sv=1e-2,
        seed=6,
    )
    engine = OneStep(nominal, recs, nthread=1)
    phase, phases = engine.phases()
    floor = calibrate_floor(engine, phase, len(phases), 1e-4, 1e-2)
    cands = C.library(engine.model, engine.qpos, engine.qvel, REC_DT)
    win = Windows(m, recs, 1e-4, 1e-2, nthread=1)
    try:
        fitter = Fitter(engine, cands, floor, confirm=win.test)
        quad = next(c for c in cands if (c.kind, c.target) == ("damping_quadratic", "right_knee"))
        step: dict = {}
        cand, theta, gain, _, lo, hi = fitter._window_test([], [(50.0, quad.step, quad)], step)
        # a test told to stop runs its first trial and leaves the rest
        first, *left = win.test([], [(quad, quad.step), (cand, theta)], stop=lambda: True)
    finally:
        win.close()
        engine.close()
    assert (cand.kind, cand.target) == ("damping", "right_knee")
    assert step["window_dissipation"]["damping"] == gain > step["window_dissipation"]["damping_quadratic"]
    assert abs(cand.value(theta, 0.002) - 0.6) < 0.15 and lo < theta < hi
    assert first is not None and first[0] == pytest.approx(step["window_dissipation"]["damping_quadratic"], rel=1e-6)
    assert left == [None]


def test_window_screen_finds_a_small_armature_the_one_step_screen_ranks_low(walker_xml, walker):
    """An ankle armature +60 % of its nominal: the window screen ranks it first of the whole
    library (its linearised gain within 30 % of the drop measured at its estimate), the fitter's
    window test accepts it when it is offered only a decoy front runner, and on clean recordings
    of the same gaits nothing in the library passes the screen's bar."""
    from dogbo.diagnose.fit import WINDOW_ACCEPT, WINDOW_SCREEN_MIN, Fitter
    from dogbo.diagnose.multistep import Windows
    from dogbo.diagnose.noise import calibrate_floor

    nominal, m = walker
    for name, hidden in (
        ("armature", twins.Hidden("armature", "right_ankle", 0.01, 0.016)),
        ("clean", twins.Hidden("clean")),
    ):
        recs = _recs(walker_xml, nominal, hidden, n=3, duration=3.0, sq=1e-4, sv=1e-2, seed=7)
        cands = C.library(m, recs[0].qpos, recs[0].qvel, REC_DT)
        win = Windows(m, recs, 1e-4, 1e-2, nthread=1)
        engine = OneStep(nominal, recs, nthread=1)
        try:
            res = win.screen([], [(c, 1.0 if c.kind == "actuator_delay" else c.step) for c in cands])
            drops = [d for _, _, d in res]
            # delays are run at their step; of the rest, the six best verified, the others not run
            assert sum(np.isfinite(d) for d, c in zip(drops, cands) if c.kind != "actuator_delay") == 6
            best = int(np.nanargmax(drops))
            if name == "clean":
                assert np.nanmax(drops) < WINDOW_SCREEN_MIN
                continue
            assert (cands[best].kind, cands[best].target) == ("armature", "right_ankle")
            gain, theta, drop = res[best]
            assert drop > 2 * WINDOW_ACCEPT and abs(gain - drop) < 0.3 * drop
            assert drop == pytest.approx(win.cost([]) - win.cost([(cands[best], theta)]), rel=1e-9)
            phase, phases = engine.phases()
            floor = calibrate_floor(engine, phase, len(phases), 1e-4, 1e-2)
            fitter = Fitter(engine, cands, floor, confirm=win.test, window_screen=win.screen)
            decoy = next(c for c in cands if (c.kind, c.target) == ("mass", "torso"))
            step: dict = {}
            cand, theta, gain, _, lo, hi = fitter._window_test([], [(40.0, 0.01, decoy), (8.0, 0.0, cands[best])], step)
            assert (cand.kind, cand.target) == ("armature", "right_ankle") and gain > WINDOW_ACCEPT
            assert lo < theta < hi and abs(cand.value(theta, 0.002) - 0.016) < 0.002
            assert "armature:right_ankle" in step["window_screen"]
            # drop-one: a stand-in window-accepted first (armature over all joints) goes once the
            # true term is in; the true term stays, refit, when a term with nothing to add comes in
            every = next(c for c in cands if (c.kind, c.target) == ("armature", "all"))
            [(_, th_all, _, _)] = win.test([], [(every, every.step)])
            fitter.window_keys = [("armature", "all")]
            accepted = [(every, th_all), (cand, theta)]
            prune: dict = {}
            fitter._prune(accepted, prune)
            assert [(c.kind, c.target) for c, _ in accepted] == [("armature", "right_ankle")]
            assert prune["dropped"] == ["armature:all"] and prune["window_drop_one"]["armature:all"] < WINDOW_ACCEPT
            fitter.window_keys, fitter.held = [("armature", "right_ankle")], {("armature", "right_ankle"): (lo, hi)}
            accepted = [(cand, theta), (decoy, 0.0)]
            prune = {}
            fitter._prune(accepted, prune)
            assert "dropped" not in prune and prune["window_drop_one"]["armature:right_ankle"] > WINDOW_ACCEPT
            assert accepted[0][0] is cand and abs(cand.value(accepted[0][1], 0.002) - 0.016) < 0.002
        finally:
            win.close()
            engine.close()


def test_cli_errors_and_atomic_output(tmp_path, walker_xml, walker, capsys):
    from dogbo.apps.cli import main

    nominal, _ = walker
    recs = _recs(walker_xml, nominal, twins.Hidden("clean"), n=2, duration=1.0)
    files = _write(recs, tmp_path / "rec")
    bad = tmp_path / "rec" / "bad.csv"
    pd.read_csv(files[1]).drop(columns=["ctrl_5"]).to_csv(bad, index=False)
    out = tmp_path / "out"
    assert (
        main(
            [
                "diagnose",
                "--model",
                str(walker_xml),
                "--recordings",
                str(files[0]),
                str(bad),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 2
    )
    assert "bad.csv: missing column(s) ctrl_5" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
    args = ["diagnose", "--model", str(walker_xml), "--recordings", str(files[0]), "--out", str(out), "--quiet"]
    assert main([*args, "--budget-s", "-5"]) == 2
    assert "budget_s must be a positive number of seconds; got -5.0" in capsys.readouterr().err
    assert not out.exists()
    assert (
        main(
            [
                "diagnose",
                "--model",
                str(tmp_path / "none.xml"),
                "--recordings",
                str(files[0]),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 2
    )
    assert "no such model file" in capsys.readouterr().err
    assert (
        main(
            [
                "diagnose",
                "--model",
                str(walker_xml),
                "--recordings",
                str(files[0]),
                "--noise-qpos",
                "1e-4",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 2
    )
    assert "give both --noise-qpos and --noise-qvel" in capsys.readouterr().err


def test_qvel_noise_estimate(walker_xml, walker):
    from dogbo.diagnose.noise import estimate_qvel_noise

    nominal, m = walker
    recs = _recs(walker_xml, nominal, twins.Hidden("clean"), n=2, duration=3.0, sq=1e-4, sv=0.01, seed=5)
    engine = OneStep(nominal, recs)
    assert estimate_qvel_noise(engine, 1e-4) == pytest.approx(0.01, rel=0.2)
    engine.close()


def test_benchmark_smoke(tmp_path, walker_xml):
    """Two short walker twins through the blind benchmark's runner and scorer; resumable."""
    from dogbo.diagnose import benchmark as B

    subject = B.walker_subject()
    subject.duration_s = 2.0
    out = tmp_path / "walker.jsonl"
    rows = B.run(subject, 2, out, first_seed=1000)
    assert [r["seed"] for r in rows] == [1000, 1001] and len(B.load(out)) == 2
    assert B.run(subject, 2, out, first_seed=1000) == rows  # resumed: nothing recomputed
    s = scoring.score(rows)
    assert s["twins"] == 2 and "class_accuracy" in s
    hidden, named, mat = scoring.confusion(rows)
    assert mat.sum() == 2


def test_biped_subject_walks(tmp_path):
    """The biped subject's MJCF and 500 Hz controller: 1 s without a fall, teacher forcing exact."""
    from dogbo.diagnose import benchmark as B

    subject = B.biped_subject(tmp_path)
    nominal = mujoco.MjModel.from_xml_path(str(subject.xml))
    m, k, _ = matched_model(nominal, REC_DT)
    assert k == 2
    twin = twins.build_twin(str(subject.xml), nominal, twins.Hidden("clean"), float(m.opt.timestep))
    rec = twins.record(
        twin,
        subject.controller(nominal, 0),
        *subject.start(nominal, 0),
        1.0,
        REC_DT,
        np.random.default_rng(0),
        sigma_qpos=0.0,
        sigma_qvel=0.0,
        stop=subject.stop,
    )
    assert rec.duration_s == pytest.approx(1.0)
    engine = OneStep(nominal, [rec])  # two model steps per sample, explicit contact pairs, tendons
    assert np.abs(engine.residual()).max() < 1e-5
    engine.close()


def _clean_fitter(walker_xml, nominal):
    from dogbo.diagnose.fit import Fitter
    from dogbo.diagnose.noise import calibrate_floor

    recs = _recs(walker_xml, nominal, twins.Hidden("clean"), n=2, duration=2.0, sq=1e-4, sv=1e-2, seed=5)
    engine = OneStep(nominal, recs, nthread=1)
    phase, phases = engine.phases()
    floor = calibrate_floor(engine, phase, len(phases), 1e-4, 1e-2)
    cands = C.library(engine.model, engine.qpos, engine.qvel, REC_DT)
    return Fitter(engine, cands, floor), cands


def test_the_completeness_sums_put_a_perfect_model_at_the_floor(walker_xml, walker):
    """The floor's mean residual is measured around smoothed states, not the true ones: subtracted
    from the recorded residuals it adds its power (a perfect walker model sits 0.56-0.58 above the
    floor's sum that way). The completeness sums compare raw residuals with raw replicates."""
    nominal, _ = walker
    fitter, _ = _clean_fitter(walker_xml, nominal)
    assert abs(fitter.sse_raw([]) / fitter.sse_floor - 1.0) < 0.15
    # the search's target and null replicates, the floor's mean subtracted
    subtracted_floor = np.mean([(fitter.w * e * e).sum() for e in fitter.floor_e])
    assert fitter.sse([]) / subtracted_floor - 1.0 > 0.3


def test_evidence_beyond_a_bound_is_not_evidence(walker_xml, walker):
    """A residual that is exactly a negative delay (a prediction) gets no evidence for a delay; the
    same residual with the opposite sign gets a large one."""
    nominal, _ = walker
    fitter, cands = _clean_fitter(walker_xml, nominal)
    delay = next(c for c in cands if (c.kind, c.target) == ("actuator_delay", "left_hip"))
    base, base_h = fitter.predict([]), fitter.predict([], instrument=True)
    s, _ = fitter.columns([], delay, base, base_h)
    noise = fitter.target - base
    scores = {}
    for sign in (1.0, -1.0):
        fitter.target = base + noise + sign * s  # a one-step delay, or one step of prediction
        wr = fitter.w * (fitter.target - base)
        [(evidence, theta, _)] = fitter.screen([], [delay], base, base_h, wr, fresh=True)
        scores[sign] = (evidence, theta)
    assert scores[1.0][0] > 1e3 and scores[1.0][1] == pytest.approx(1.0, abs=0.2)
    assert scores[-1.0] == (0.0, 0.0)


def test_evidence_beyond_a_bound_away_from_the_current_value_is_kept(walker_xml, walker):
    """A residual that asks for a mass change past the -90 % bound still points the admissible way:
    it keeps the evidence of the same residual with the opposite sign, and the estimate stops at the
    bound."""
    nominal, _ = walker
    fitter, cands = _clean_fitter(walker_xml, nominal)
    mass = next(c for c in cands if c.kind == "mass" and c.lower() < 0)
    base, base_h = fitter.predict([]), fitter.predict([], instrument=True)
    s, _ = fitter.columns([], mass, base, base_h)
    noise = fitter.target - base
    scores = {}
    for k in (2.0, -2.0):
        fitter.target = base + noise + k * s
        wr = fitter.w * (fitter.target - base)
        [(evidence, theta, _)] = fitter.screen([], [mass], base, base_h, wr, fresh=True)
        scores[k] = (evidence, theta)
    assert scores[2.0][0] > 1e3 and scores[2.0][1] == pytest.approx(2.0, rel=0.2)
    assert scores[-2.0][0] == pytest.approx(scores[2.0][0], rel=0.05)
    assert scores[-2.0][1] == mass.lower()


def test_dissipation_rivals_are_refit(walker_xml, walker):
    """Screened as quadratic drag, a residual made of viscous damping is refit as viscous damping."""
    nominal, _ = walker
    fitter, cands = _clean_fitter(walker_xml, nominal)
    lin = next(c for c in cands if (c.kind, c.target) == ("damping", "right_knee"))
    quad = next(c for c in cands if (c.kind, c.target) == ("damping_quadratic", "right_knee"))
    truth = 20 * lin.step
    fitter.target = fitter.target - fitter.predict([]) + fitter.predict([(lin, truth)])
    cand, theta = fitter.refine([], quad, 0.0)
    assert cand == lin and theta == pytest.approx(truth, rel=0.1)
    cand, _ = fitter.refine([], lin, 0.0)  # and the screened kind itself stays when it is right
    assert cand == lin


@pytest.mark.parametrize("truth", ["right_knee", "all"])
def test_a_group_term_is_named_only_when_its_members_fit_worse(walker_xml, walker, truth):
    """Screened as the all-joint armature, a residual made of one knee's armature is named as that
    knee's; one made of every joint's armature keeps the group's name."""
    nominal, _ = walker
    fitter, cands = _clean_fitter(walker_xml, nominal)
    group = next(c for c in cands if (c.kind, c.target) == ("armature", "all"))
    true = next(c for c in cands if (c.kind, c.target) == ("armature", truth))
    fitter.target = fitter.target - fitter.predict([]) + fitter.predict([(true, 20 * true.step)])
    base, base_h = fitter.predict([]), fitter.predict([], instrument=True)
    wr = fitter.w * (fitter.target - base)
    pool = [c for c in cands if c.kind == "armature"]
    scores = fitter.screen([], pool, base, base_h, wr, fresh=True)
    c, theta = fitter.refine([], group, next(th for _, th, x in scores if x is group))
    step: dict = {}
    named, value = fitter._parsimony([], c, theta, scores, step)
    assert (named.kind, named.target) == ("armature", truth)
    assert value == pytest.approx(20 * true.step, rel=0.1)
    assert step["parsimony"]["member"].startswith("armature:")
    assert (step["parsimony"]["group_excess"] < 100) == (truth != "all")


@pytest.mark.parametrize("ratio", [0.3, 0.15])
def test_slippery_ground_is_named_though_the_model_sticks(tmp_path, ratio):
    """The biped on a floor at 0.3 x its friction slips; the nominal model's feet stick, so friction's
    tangent at the nominal value is flat: the long secant names it. At 0.15 x the biped, starting
    from rest, falls within 0.8 s; the true model then leaves the training NRMSE at 1.5 (the floor
    is low where the feet slip and the robot falls), so the NRMSE rule of completeness left the
    found friction unnamed; the explained share (95 %) names it."""
    from dogbo.diagnose import benchmark as B
    from dogbo.diagnose import diagnose_recordings
    from dogbo.diagnose.fit import SECANTS

    assert min(SECANTS["ground_friction"]) * 0.05 <= -0.5  # reaches well below the nominal friction
    subject = B.biped_subject(tmp_path)
    nominal = mujoco.MjModel.from_xml_path(str(subject.xml))
    m, _, _ = matched_model(nominal, REC_DT)
    mu = float(nominal.pair_friction[0, 0])
    hidden = twins.Hidden("ground_friction", "floor", mu, ratio * mu)
    twin = twins.build_twin(str(subject.xml), nominal, hidden, float(m.opt.timestep))
    rng = np.random.default_rng(1)
    recs = [
        twins.record(
            twin,
            subject.controller(nominal, i),
            *subject.start(nominal, i),
            3.0,
            REC_DT,
            rng,
            name=f"r{i}",
            stop=subject.stop,
        )
        for i in range(4)
    ]
    dg, _ = diagnose_recordings(subject.xml, recs[:3], recs[3:])
    top = max(dg["effects"], key=lambda e: e["confidence"])
    assert (top["kind"], top["target"]) == ("ground_friction", "floor")
    assert top["value"] == pytest.approx(ratio * mu, rel=0.1)
    one = dg["fit"]["heldout_one_step_nrmse"]
    assert one["after"] < one["before"]


def test_out_dir_with_other_files_is_refused(tmp_path, walker_xml, walker, capsys):
    from dogbo.apps.cli import main

    nominal, _ = walker
    files = _write(_recs(walker_xml, nominal, twins.Hidden("clean"), n=2, duration=1.0), tmp_path / "rec")
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert (
        main(
            [
                "diagnose",
                "--model",
                str(walker_xml),
                "--recordings",
                *map(str, files),
                "--out",
                str(out),
                "--quiet",
                "--no-report",
            ]
        )
        == 2
    )
    assert "holds other files than an earlier diagnosis" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "keep me" and not list(tmp_path.glob(".mine.*"))


def test_too_short_recordings_are_refused(tmp_path, walker_xml, walker, capsys):
    from dogbo.apps.cli import main

    nominal, _ = walker
    long = _recs(walker_xml, nominal, twins.Hidden("clean"), n=1, duration=1.0)
    short = _recs(walker_xml, nominal, twins.Hidden("clean"), n=1, duration=0.2)  # 100 samples: loads fine
    files = _write(long, tmp_path / "a") + _write(short, tmp_path / "b")
    out = tmp_path / "out"
    assert (
        main(
            [
                "diagnose",
                "--model",
                str(walker_xml),
                "--recordings",
                str(files[1]),
                "--heldout",
                str(files[0]),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 2
    )
    assert "r0.csv: 0.2 s long; a training recording needs at least 0.3 s" in capsys.readouterr().err
    assert not out.exists()


# -- root joints, mass aliases, stratified twins ----------------------------------------------
_TREE = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="static"><geom type="box" size=".1 .1 .1" contype="0" conaffinity="0"/>
      <body name="base" pos="0 0 1">
        <joint name="bx" type="slide" axis="1 0 0"/><joint name="bz" type="slide" axis="0 0 1"/>
        <joint name="by" type="hinge" axis="0 1 0"/>
        <geom type="box" size=".2 .1 .1" mass="5"/>
        <body name="side_l" pos="0 .2 0"><geom type="sphere" size=".05" mass="1"/></body>
        <body name="side_r" pos="0 -.2 0"><geom type="sphere" size=".05" mass="1"/></body>
        <body name="front" pos=".2 0 0"><geom type="sphere" size=".05" mass="1"/></body>
        <body name="leg"><joint name="hip" axis="0 1 0"/><geom type="capsule" fromto="0 0 0 0 0 -.5" size=".04"/></body>
      </body>
    </body>
    <body name="arm" pos="2 0 1"><joint name="shoulder" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 .5 0 0" size=".04"/></body>
    <body name="pendulum" pos="-2 0 1"><joint name="pivot" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 .5 0 0" size=".04"/></body>
  </worldbody>
  <actuator><motor joint="hip"/><motor joint="shoulder"/></actuator>
</mujoco>
"""


def test_root_joints_are_the_floating_base():
    """The unactuated multi-joint base under static bodies is the root; actuated or single hinges are not."""
    m = mujoco.MjModel.from_xml_string(_TREE)
    roots = [m.joint(j).name for j in range(m.njnt) if C.root_joint(m, j)]
    assert roots == ["bx", "bz", "by"]
    assert [m.joint(j).name for j in twins.hinge_joints(m)] == ["hip", "shoulder", "pivot"]
    # an actuator on a base joint makes it a driven joint, not a floating base
    driven = mujoco.MjModel.from_xml_string(_TREE.replace('<motor joint="hip"/>', '<motor joint="bx"/>'))
    assert not any(C.root_joint(driven, j) for j in range(driven.njnt))


def test_mirrored_welded_bodies_are_one_mass_candidate():
    """Two bodies welded at mirror positions of a planar model are aliases; a third elsewhere is not."""
    m = mujoco.MjModel.from_xml_string(_TREE)
    rng = np.random.default_rng(0)
    qpos = 0.3 * rng.standard_normal((20, m.nq))
    qvel = rng.standard_normal((20, m.nv))
    mass = {c.target: c.aliases for c in C.library(m, qpos, qvel, 0.002) if c.kind == "mass"}
    assert mass["side_l"] == ("side_r",) and "side_r" not in mass
    assert mass["front"] == () and mass["base"] == ()
    # the oracle of a hidden change of the alias body maps onto the named candidate, in kg
    cands = C.library(m, qpos, qvel, 0.002)
    c, theta = theta_of(cands, {"kind": "mass", "target": "side_r", "nominal": 1.0, "value": 1.2}, 0.002)
    assert c.target == "side_l" and theta == pytest.approx(0.2)


def test_alias_counts_as_located():
    e = {"kind": "mass", "target": "hip_left", "aliases": ["hip_right"]}
    assert scoring.located(e, {"target": "hip_right"}) and scoring.located(e, {"target": "hip_left"})
    assert not scoring.located(e, {"target": "torso"})
    assert not scoring.located({"kind": "mass", "target": "hip_left"}, {"target": "hip_right"})


def test_stratified_twins_cycle_the_classes(walker):
    _, m = walker
    vrms, inertia = np.ones(m.nv), np.ones(m.nv)
    classes = ("damping", "mass", "ground_friction")
    kinds = [twins.draw_hidden(m, s, vrms, inertia, classes=classes, stratified=True).kind for s in range(6)]
    assert kinds == list(classes) * 2
    a = twins.draw_hidden(m, 7, vrms, inertia, classes=classes, stratified=True)
    assert a == twins.draw_hidden(m, 7, vrms, inertia, classes=classes, stratified=True)  # seeded


# -- opt-in contact offsets ----------------------------------------------------------------------
def test_contact_offset_is_opt_in_and_edits_like_the_spec(walker_xml, walker):
    nominal, _ = walker
    qpos, qvel = np.tile(nominal.qpos0, (3, 1)), np.ones((3, nominal.nv))
    assert not [c for c in C.library(nominal, qpos, qvel, REC_DT) if c.kind == "contact_offset"]
    with pytest.raises(ValueError, match="unknown extra candidate kinds"):
        C.library(nominal, qpos, qvel, REC_DT, extra=("foot_size",))
    lib = C.library(nominal, qpos, qvel, REC_DT, extra=("contact_offset",))
    offsets = {c.target: c for c in lib if c.kind == "contact_offset"}
    assert {"right_foot", "left_foot"} <= set(offsets)
    assert offsets["right_foot"].lower() == pytest.approx(0.0)  # geom contacts: the larger margin wins
    effect = {"kind": "other", "physics": "contact_offset", "target": "right_foot", "value": 0.004}
    edited, _ = C.apply(nominal, [theta_of(lib, effect, REC_DT)])
    spec = mujoco.MjSpec.from_file(str(walker_xml))
    apply_effect(spec, nominal, "contact_offset", "right_foot", 0.004)
    np.testing.assert_allclose(spec.compile().geom_margin, edited.geom_margin)
    # explicit pairs: the pair's margin, either sign
    m = mujoco.MjModel.from_xml_string(
        _TREE.replace("</worldbody>", "</worldbody><contact><pair geom1='floor' geom2='toe'/></contact>").replace(
            '<geom type="capsule" fromto="0 0 0 0 0 -.5" size=".04"/></body>',
            '<geom name="toe" type="capsule" fromto="0 0 0 0 0 -.5" size=".04"/></body>',
        )
    )
    lib = C.library(m, np.tile(m.qpos0, (3, 1)), np.ones((3, m.nv)), REC_DT, extra=("contact_offset",))
    toe = next(c for c in lib if c.kind == "contact_offset" and c.target == "toe")
    assert toe.pairs == (0,) and toe.lower() < 0
    edited, _ = C.apply(m, [(toe, -0.003)])
    assert edited.pair_margin[0] == pytest.approx(-0.003)


def test_diagnose_names_a_hidden_contact_offset(tmp_path, walker_xml, walker):
    """A walker whose right foot meets the ground 4 mm early: named with the opt-in term, close in value."""
    from dogbo.diagnose import diagnose_recordings

    nominal, m = walker
    recs = _recs(
        walker_xml,
        nominal,
        twins.Hidden("contact_offset", "right_foot", 0.0, 0.004),
        n=4,
        duration=3.0,
        sq=1e-4,
        sv=1e-2,
    )
    dg, _ = diagnose_recordings(walker_xml, recs[:3], recs[3:], extra_terms=("contact_offset",))
    top = max(dg["effects"], key=lambda e: e["confidence"])
    assert (top["kind"], top.get("physics"), top["target"]) == ("other", "contact_offset", "right_foot")
    assert top["value"] == pytest.approx(0.004, rel=0.05)
    # the floor is recalibrated on the corrected contacts: nothing is left over, nothing else named
    assert dg["verdict"] == "named" and len(dg["effects"]) == 1
    one = dg["fit"]["heldout_one_step_nrmse"]
    assert one["after"] < 1.3 < one["before"]


def test_the_oracle_of_a_ground_twin_is_measured_over_its_own_floor(walker_xml, walker):
    """The benchmark's oracle NRMSE is measured as a corrected model's is: a ground term changes the
    contacts, and so the noise floor, and is measured over the floor of the model it describes; a
    mass is measured over the nominal model's held-out floor. (Over the nominal floor a cheetah
    ground friction named at × 0.17 against a true × 0.16 "closed" 76 % of the oracle's gap.)"""
    from dogbo.diagnose.pipeline import _nrmse, contact_phases_like, oracle_nrmse, theta_of

    nominal, m = walker
    sq, sv = 1e-4, 1e-2
    for hidden, own in (
        (twins.Hidden("ground_friction", "floor", 0.7, 0.2), True),
        (twins.Hidden("mass", "torso", float(nominal.body_mass[1]), 1.2 * float(nominal.body_mass[1])), False),
    ):
        recs = _recs(walker_xml, nominal, hidden, n=3, duration=1.5, sq=sq, sv=sv, seed=3)
        got = oracle_nrmse(walker_xml, recs[:2], recs[2:], [hidden.as_dict()], sq, sv)
        engine, held = OneStep(nominal, recs[:2], nthread=1), OneStep(nominal, recs[2:], nthread=1)
        _, phases = engine.phases()
        cands = C.library(engine.model, engine.qpos, engine.qvel, REC_DT)
        hphase, _ = contact_phases_like(held, phases)
        om, ot = C.apply(engine.model, [theta_of(cands, hidden.as_dict(), float(engine.model.opt.timestep))])
        over = {
            which: _nrmse(held, calibrate_floor(held, hphase, len(phases), sq, sv, seed=1, model=mm), hphase, om, ot)
            for which, mm in (("own", om), ("nominal", None))
        }
        engine.close()
        held.close()
        assert got == pytest.approx(over["own" if own else "nominal"], rel=1e-9)
        if own:
            assert abs(over["own"] - over["nominal"]) > 1e-3 * over["own"]  # the floors do differ
