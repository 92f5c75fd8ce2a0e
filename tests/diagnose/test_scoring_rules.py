"""The scorer's rules on stored rows: the cap beside unexplained structure, and inert twins."""

import numpy as np
import pytest

from dogbo.diagnose import pipeline as D
from dogbo.diagnose import scoring


def _row(effects, unexplained, kind="damping", before=2.0, oracle=1.0):
    return {
        "effects": effects,
        "unexplained": unexplained,
        "located": list(unexplained),
        "hidden": {"kind": kind, "target": "knee"},
        "fit": {"heldout_one_step_nrmse": {"before": before, "oracle": oracle}},
        "seed": 1,
    }


def test_a_name_beside_located_structure_is_capped_and_one_alone_is_not():
    eff = [{"kind": "damping", "target": "knee", "confidence": 0.99}]
    cell = {"dof": "knee", "phase": "all", "excess": 10 * D.LOC_EXCESS_ALL}
    capped = scoring.relocate(_row(eff, [cell]))
    assert capped["verdict"] == "named_and_unexplained"
    assert capped["effects"][0]["confidence"] == D.UNEXPLAINED_CAP
    alone = scoring.relocate(_row(eff, []))
    assert alone["verdict"] == "named" and alone["effects"][0]["confidence"] == 0.99


def test_a_refuted_cell_is_kept_below_the_location_bars():
    cell = {"dof": "knee", "phase": "all", "excess": 0.0, "refuted": True}
    row = scoring.relocate(_row([], [cell]))
    assert row["verdict"] == "unexplained" and row["unexplained"] == [cell]


def test_a_hidden_effect_that_changes_nothing_is_inert():
    assert scoring.inert(_row([], [], before=2.0, oracle=2.0))
    assert not scoring.inert(_row([], [], before=2.0, oracle=1.5))
    assert not scoring.inert(_row([], [], kind="clean", before=2.0, oracle=2.0))


def test_structure_left_ignores_a_last_best_its_refit_found_nothing_in():
    from dogbo.diagnose.fit import ACCEPT_EVIDENCE, WINDOW_ACCEPT, structure_left

    accepted = {"best": "damping:knee", "evidence": 689.0, "accepted": True}
    mirage = {
        "best": "ground_friction:floor",
        "evidence": 637.0,
        "rejected_by_refit": True,
        "window_tests": {"ground_friction:floor": -43.0, "armature:hip": 5.6},
        "window_screen": {"mass:foot": 18.6},
        "accepted": False,
    }
    # what the windows verified, in evidence units, not the refuted linearised T
    assert structure_left([accepted, mirage]) == pytest.approx(18.6 * ACCEPT_EVIDENCE / WINDOW_ACCEPT)
    # without a window test the linearised evidence stands; below the bar it is what is left
    assert structure_left([accepted, {**mirage, "window_tests": {}, "window_screen": {}}]) == 637.0
    below = {"best": "mass:torso", "evidence": 80.0, "accepted": False, "window_tests": {"mass:torso": 50.0}}
    assert structure_left([accepted, below]) == 80.0
    # a search that ended on an acceptance measured nothing after it
    assert structure_left([accepted]) == 0.0
    assert structure_left([]) == 0.0
    # ... unless the budget cut it there: then its last screen's runners-up are what is left
    last = {**accepted, "runner_evidence": [461.0, 255.0, 231.0]}
    assert structure_left([last], cut=True) == 461.0
    assert structure_left([last]) == 0.0
    assert structure_left([accepted], cut=True) == 0.0  # a screen of one candidate: nothing beside it
    assert structure_left([accepted, below], cut=True) == 80.0  # cut after a rejection: as before


def test_terms_over_the_bar_never_end_as_no_mismatch():
    """A search that accepted terms which all ended weak (or refuted), with no cell over the
    location bars, reports a mismatch where the excess is largest; with no such term, none."""
    from dogbo.diagnose.pipeline import decide

    for refuted, weak in ((False, True), (True, False)):
        verdict, cells = decide([], [], [], refuted, weak, ("knee", 42.0, 500.0))
        assert verdict == "unexplained"
        assert cells == [{"dof": "knee", "phase": "all", "excess": 42.0, "refuted": refuted, "terms": True}]
    assert decide([], [], [], False, False, ("knee", 42.0, 500.0)) == ("no_mismatch", [])
    located = [{"dof": "hip", "phase": "stance", "excess": 9.0, "significant": True}]
    assert decide([], located, [], False, True, ("knee", 42.0, 500.0)) == (
        "unexplained",
        [{"dof": "hip", "phase": "stance", "excess": 9.0}],
    )
    effects = [{"kind": "damping", "confidence": 0.99}]
    verdict, _ = decide(effects, [], [{"dof": "hip"}], False, False, ("knee", 1.0, 50.0))
    assert verdict == "named_and_unexplained" and effects[0]["confidence"] < 0.99


def test_refuted_terms_within_the_floors_own_error_are_no_mismatch():
    """Refuted terms over a worst excess of 3.7 %, with the floor's level known to 2.3 % (a clean
    cheetah twin's estimated qvel noise): within three standard errors, so ``no_mismatch``; the
    same excess on a declared (exact) floor with a replicate z of 40, or an excess of 22 % on the
    estimated one, is a mismatch."""
    from dogbo.diagnose.pipeline import FLOOR_Z, decide, floor_sd, within_floor

    assert decide([], [], [], True, False, ("bfoot", 0.037, 40.0), 0.023) == ("no_mismatch", [])
    assert decide([], [], [], True, False, ("bfoot", 0.037, 40.0), 0.0)[0] == "unexplained"
    assert decide([], [], [], False, True, ("fshin", 0.22, 200.0), 0.023)[0] == "unexplained"
    assert floor_sd(0.09, 3.0, 0.04) == pytest.approx(0.05)  # replicates 0.03 and the level 0.04
    assert within_floor(0.0, 0.0, 0.0) and not within_floor(1.0, 2 * FLOOR_Z, 0.0)
    assert within_floor(-0.01, -1.0, 0.0)  # below the floor: nothing to report
    # a floor of unknown level (the noise could not be estimated) vouches for nothing
    assert not within_floor(0.0, 0.0, float("inf"))
    assert decide([], [], [], True, False, ("bfoot", 0.037, 40.0), float("inf"))[0] == "unexplained"


def test_refuted_terms_need_the_excess_to_replicate_on_the_heldout_recordings():
    """A clean hopper twin's waist stands 20 % (6 standard errors) over a floor biased on its
    training trajectories, and 4 % below its floor held out: the excess does not replicate, so
    ``no_mismatch``; a cheetah ground stiffness's 37 % replicates held out (105 %, z 22): a
    mismatch. Not measured held out (None): the training excess decides alone."""
    from dogbo.diagnose.pipeline import decide

    clean = ("waist", 0.203, 9.24)
    assert decide([], [], [], True, False, clean, 0.024)[0] == "unexplained"
    assert decide([], [], [], True, False, clean, 0.024, None)[0] == "unexplained"
    assert decide([], [], [], True, False, clean, 0.024, (-0.041, -0.9)) == ("no_mismatch", [])
    assert decide([], [], [], False, True, clean, 0.024, (0.05, 1.5)) == ("no_mismatch", [])
    verdict, cells = decide([], [], [], True, False, ("fshin", 0.372, 9.0), 0.02, (1.049, 40.0))
    assert verdict == "unexplained" and cells[0]["dof"] == "fshin"
    # the held-out excess alone never makes a mismatch: the training excess must stand first
    assert decide([], [], [], True, False, ("bfoot", 0.03, 1.0), 0.02, (1.0, 40.0)) == ("no_mismatch", [])
    # a floor of unknown level vouches for nothing, held out either
    assert decide([], [], [], True, False, clean, float("inf"), (-0.041, -0.9))[0] == "unexplained"


def test_the_reported_dof_is_the_worst_one_that_replicates_held_out():
    """Walker twin 5032 (a left-knee friction): the training excess is largest at the left hip
    (125 %), which the held-out recording does not share; the right hip (81 %, z 21) stands there
    too (78 %, z 16): it is the DoF reported. With none that replicates, the training worst."""
    from dogbo.diagnose.pipeline import replicated_worst

    # DoFs: 0 root, 1 left_hip, 2 right_hip, 3 left_knee
    ex = np.array([9.0, 1.246, 0.812, 0.30])
    z = np.array([90.0, 40.0, 30.0, 20.0])
    hex_ = np.array([9.0, 0.001, 0.779, 0.20])
    hz = np.array([90.0, 0.05, 20.0, 12.0])
    assert replicated_worst(ex, z, hex_, hz, [1, 2, 3], 0.02) == 2
    assert replicated_worst(ex, z, np.zeros(4), np.zeros(4), [1, 2, 3], 0.02) == 1
    # an unknown floor level vouches for nothing: every DoF counts, the training worst is reported
    assert replicated_worst(ex, z, np.zeros(4), np.zeros(4), [1, 2, 3], float("inf")) == 1


def test_rescoring_keeps_a_mismatch_left_by_accepted_terms():
    """The cell a weak or refuted term left is no location-bar cell: rescoring keeps it."""
    from dogbo.diagnose.scoring import relocate

    cell = {"dof": "knee", "phase": "all", "excess": 1.0, "refuted": False, "terms": True}
    row = {"verdict": "unexplained", "effects": [], "unexplained": [cell], "located": []}
    assert relocate(row)["verdict"] == "unexplained"
    assert relocate({**row, "unexplained": [{**cell, "terms": False}]})["verdict"] == "no_mismatch"


def test_class_accuracy_where_the_data_show_the_effect():
    """Twins whose oracle fits the held-out data better than the nominal model by more than
    ORACLE_GAIN are scored apart: a miss the oracle cannot tell from the nominal model is not one."""

    def row(seed, named, gain):
        eff = [{"kind": "damping", "target": "knee", "nominal": 1.0, "value": 2.0, "interval": [1.9, 2.1],
                "confidence": 0.99, "aliases": []}] if named else []  # fmt: skip
        r = _row(eff, [], before=1.5, oracle=1.5 - gain)
        r.update(seed=seed, verdict="named" if named else "no_mismatch", seconds=10.0)
        r["fit"]["heldout_one_step_nrmse"]["after"] = 1.5 - (gain if named else 0.0)
        r["hidden"].update(nominal=1.0, value=2.0)
        return r

    rows = [row(1, True, 0.2), row(2, False, 0.2), row(3, False, 0.001), row(4, True, 0.005)]
    s = scoring.score(rows)
    assert s["class_accuracy"]["damping"] == (0.5, 4)
    assert s["class_accuracy_shown"] == (0.5, 2)
    assert scoring.score(rows[2:])["class_accuracy_shown"] == (None, 0)
