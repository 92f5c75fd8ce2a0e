"""scripts/diagnose_rerun.py: which rows are at the budget's edge, and the merge of their re-runs."""

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("diagnose_rerun", REPO / "scripts" / "diagnose_rerun.py")
rerun = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rerun)


def _row(seed, seconds, hit=False, verdict="named"):
    return {
        "subject": "hopper",
        "seed": seed,
        "hidden": {"kind": "mass", "target": "torso", "value": 1.0},
        "verdict": verdict,
        "effects": [],
        "seconds": seconds,
        "budget": {"hit": hit},
    }


def test_rows_at_the_edge_are_budget_hits_or_slow_ones():
    assert rerun.at_edge(_row(1, 10.0, hit=True), 45.0)
    assert rerun.at_edge(_row(1, 50.0), 45.0)
    assert not rerun.at_edge(_row(1, 44.0), 45.0)
    assert not rerun.at_edge({**_row(1, 44.0), "budget": None}, 45.0)


def test_rows_of_refuted_terms_are_those_whose_verdict_they_gave():
    """Terms over the bar that all ended weak or refuted, nothing named: ``unexplained`` at the
    worst DoF, or ``no_mismatch`` within the floor's margin; not a located cell, not a clean search."""
    weak = [{"kind": "armature", "target": "all", "value": 0.1, "share": 0.0}]
    terms = {
        **_row(1, 20.0, verdict="unexplained"),
        "unexplained": [{"dof": "knee", "terms": True}],
        "weak_terms": weak,
    }
    located = {
        **_row(2, 20.0, verdict="unexplained"),
        "unexplained": [{"dof": "knee", "phase": "all"}],
        "weak_terms": weak,
    }
    margin = {**_row(4, 20.0, verdict="no_mismatch"), "unexplained": [], "weak_terms": weak}
    named = {**margin, "verdict": "named", "effects": [{"kind": "mass", "target": "torso", "confidence": 0.9}]}
    assert rerun.refuted_terms(terms)
    assert rerun.refuted_terms(margin)
    assert not rerun.refuted_terms(located)
    assert not rerun.refuted_terms(named)
    assert not rerun.refuted_terms({**terms, "weak_terms": []})
    assert not rerun.refuted_terms(_row(3, 20.0, verdict="no_mismatch"))  # nothing accepted at all
    assert set(rerun.SELECT) == {"edge", "refuted_terms", "window_tests", "held_drops"}


def test_rows_the_heldout_need_can_reach_have_two_terms_one_weak():
    """The survivors' refit runs when the held-out need drops a term and keeps another: rows with
    two or more terms (named or weak), one of them weak, are picked; one term, or none weak, not."""
    mass = {"kind": "mass", "target": "torso", "confidence": 0.9}
    weak = {"kind": "ground_stiffness", "target": "floor", "value": 0.01, "share": 0.2}
    pair = {**_row(1, 20.0, verdict="named"), "effects": [mass], "weak_terms": [weak]}
    both_weak = {**_row(2, 20.0, verdict="unexplained"), "weak_terms": [weak, {**weak, "kind": "ground_damping"}]}
    assert rerun.held_drops(pair) and rerun.held_drops(both_weak)
    assert not rerun.held_drops({**pair, "effects": []})  # one term only
    assert not rerun.held_drops({**pair, "effects": [mass, mass], "weak_terms": []})  # none dropped
    assert rerun.SELECT["held_drops"] is rerun.held_drops


def test_merge_replaces_only_the_rerun_rows(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    results = tmp_path / "res" / "hopper_classes.jsonl"
    results.parent.mkdir()
    rows = [_row(3, 20.0), _row(1, 61.0, hit=True), _row(2, 30.0)]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    scratch = tmp_path / "scratch"
    src = rerun._scratch(scratch, results)
    src.parent.mkdir(parents=True)
    src.write_text(json.dumps(_row(1, 55.0, verdict="unexplained")) + "\n")
    rerun.merge([results], scratch)
    got = [json.loads(line) for line in results.read_text().splitlines()]
    assert [r["seed"] for r in got] == [1, 2, 3]  # as the benchmark loads them: by seed
    assert got[0]["seconds"] == 55.0 and got[0]["verdict"] == "unexplained"
    assert got[1] == rows[2] and got[2] == rows[0]
    assert "61.0 -> 55.0 s" in capsys.readouterr().out
    assert list(results.parent.iterdir()) == [results]  # no temporary file left beside it


@pytest.mark.parametrize("shard", ["2/2", "a/b", "1"])
def test_a_bad_shard_is_refused(tmp_path, shard, capsys):
    f = tmp_path / "r.jsonl"
    f.write_text("")
    with pytest.raises(SystemExit):
        rerun.main([str(f), "--scratch", str(tmp_path), "--shard", shard])
    assert "--shard must be k/n" in capsys.readouterr().err
