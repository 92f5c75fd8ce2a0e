import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dogbo.results import claims

REPO = Path(__file__).resolve().parents[2]


def cell(controller, simulator, perturbation, method, first_walks, ntrials, seed=claims.SELECTION_SEED, wall_s=60.0):
    """A setting whose run r first walks at trial first_walks[r] (None: never)."""
    rows = []
    for run, first in enumerate(first_walks):
        for trial in range(1, ntrials + 1):
            walked = first is not None and trial >= first
            rows.append(
                dict(
                    controller=controller,
                    simulator=simulator,
                    perturbation=perturbation,
                    method=method,
                    run=run,
                    trial=trial,
                    walked_so_far=walked,
                    best_cost=10.0 if walked else 90.0,
                    cost=10.0 if walked else 90.0,
                    seed=seed + run,
                    wall_s=wall_s,
                    setting_key=f"{controller}-{simulator}-{perturbation}-{method}-{seed}",
                )
            )
    return pd.DataFrame(rows)


def early(n_walk, n=50, at=3):
    return [at] * n_walk + [None] * (n - n_walk)


def figure2(adjusted=48, se5=47, se9=30, adjusted_hi=48):
    parts = []
    for ctrl, ps, trials in (("5d", (0.2, 0.4, 0.6), 20), ("9d", (0.2, 0.4, 0.6), 20), ("50d", (0.2, 0.4, 0.5), 30)):
        for p in ps:
            parts.append(
                cell(ctrl, "hardware", p, "adjusted_dog", early(adjusted_hi if p == ps[-1] else adjusted), trials)
            )
        parts.append(cell(ctrl, "hardware", ps[-1], "se", early(se5 if ctrl == "5d" else se9), trials))
        for p in ps[:-1]:
            parts.append(cell(ctrl, "hardware", p, "se", early(se5 if ctrl == "5d" else se9), trials))
    return pd.concat(parts, ignore_index=True)


def verdicts(df):
    t = claims.claims_table(df)
    return dict(zip(t.paper, t.verdict))


def test_figure2_claims_reproduced_when_the_numbers_say_so():
    v = verdicts(figure2())
    assert v["5-D: adjusted DoG finds walking controllers in < 10 trials up to ±60 %"] == claims.REPRODUCED
    assert v["9-D: adjusted DoG finds walking controllers in < 10 trials up to ±60 %"] == claims.REPRODUCED
    assert v["SE deteriorates from 5-D to 9-D"] == claims.REPRODUCED
    assert v["adjusted DoG does not degrade as the perturbation grows"] == claims.REPRODUCED
    assert v["with no boom the cost prior can do worse than plain SE"] == claims.NOT_RUN  # no Figure 3 tables


def test_figure2_claims_not_reproduced_say_why():
    t = claims.claims_table(figure2(adjusted=44, se9=46, adjusted_hi=40))
    row = t.set_index("paper").loc
    finds = row["5-D: adjusted DoG finds walking controllers in < 10 trials up to ±60 %"]
    assert finds.verdict == claims.NOT_REPRODUCED and "±20%" in finds.why and "88% (44/50)" in finds.ours
    assert row["SE deteriorates from 5-D to 9-D"].verdict == claims.NOT_REPRODUCED  # 46 vs 47: within noise
    degrade = row["adjusted DoG does not degrade as the perturbation grows"]
    assert degrade.verdict == claims.NOT_REPRODUCED and "5d" in degrade.why


def test_a_walk_after_the_checkpoint_does_not_count():
    df = cell("5d", "hardware", 0.6, "adjusted_dog", [11] * 50, 20)
    assert claims.Results(df).walked("5d", "hardware", 0.6, "adjusted_dog", 10) == (0, 50)
    assert claims.Results(df).walked("5d", "hardware", 0.6, "adjusted_dog", 11) == (50, 50)
    assert claims.Results(df).walked("5d", "hardware", 0.6, "adjusted_dog", 21) is None  # not run that far


def test_figure3_claims():
    parts = [
        cell("50d", "simple_gears", 0.0, "adjusted_dog", early(50, at=30), 50),
        cell("50d", "no_boom", 0.0, "adjusted_dog", early(49, at=30), 50),
        cell("50d", "simple_gears", 0.0, "ite", early(48), 50),
        cell("50d", "no_boom", 0.0, "ite", early(20), 50),
        cell("50d", "no_boom", 0.0, "cost_prior", early(10), 50),
        cell("50d", "no_boom", 0.0, "se", early(30), 50),
    ]
    v = verdicts(pd.concat(parts, ignore_index=True))
    assert v["adjusted DoG finds walkers in < 50 trials in all 50 runs under both simulators"] == claims.NOT_REPRODUCED
    assert v["IT&E is very sample-efficient with simple gears, suffers with no boom"] == claims.REPRODUCED
    assert v["with no boom the cost prior can do worse than plain SE"] == claims.REPRODUCED


def test_all_runs_claim_fails_on_one_simulator_before_the_other_is_run():
    claim = "adjusted DoG finds walkers in < 50 trials in all 50 runs under both simulators"
    short = cell("50d", "simple_gears", 0.0, "adjusted_dog", early(47, at=30), 50)
    assert verdicts(short)[claim] == claims.NOT_REPRODUCED
    every = cell("50d", "simple_gears", 0.0, "adjusted_dog", early(50, at=30), 50)
    assert verdicts(every)[claim] == claims.NOT_RUN  # no_boom still to run


def test_goals_of_the_recommended_method_on_both_draws():
    parts = [
        cell("5d", "hardware", 0.6, claims.RECOMMENDED, early(49), 20),
        cell("5d", "hardware", 0.6, "dog", early(47), 20),
        cell("5d", "hardware", 0.6, claims.RECOMMENDED, early(45), 20, seed=claims.CONFIRMATION_SEED),
        cell("5d", "hardware", 0.6, "se", early(48), 20, seed=claims.CONFIRMATION_SEED),
        cell("5d", "hardware", 0.6, "adjusted_dog", early(50), 20, seed=claims.CONFIRMATION_SEED),
    ]
    g = claims.goals_table(pd.concat(parts, ignore_index=True)).set_index("setting")
    row = g.loc["5d, map hardware, ±60%"]
    assert row["selection (runs 1-50)"].startswith("98% (49/50) ✓")
    conf = row["confirmation (runs 101-150)"]
    assert conf.startswith("90% (45/50) ✗") and "(below se)" in conf
    # the reference protocol is shown beside, never a rival the goal is checked against
    assert "adjusted_dog 100% (50/50)" in conf and "adjusted_dog)" not in conf and "adjusted_dog," not in conf
    assert g.loc["9d, map hardware, ±60%", "selection (runs 1-50)"] == claims.NOT_RUN
    # no rival run: the cell is the method's own number, with nothing trailing
    assert g.loc["5d, map hardware, ±60%", "confirmation (runs 101-150)"].count(";") == 1
    alone = claims.goals_table(cell("50d", "simple_gears", 0.0, claims.RECOMMENDED, early(50), 50)).set_index("setting")
    assert alone.loc["50d, map simple_gears, ±0%", "selection (runs 1-50)"] == "100% (50/50) ✓"


def test_a_missed_goal_says_why_from_the_tables():
    """9-D ±60 %: dogbo 43 of 50, DoG 46 (the best), DoG with no mismatch 47: the why names the
    ceiling, the no-mismatch level and the run-by-run split against DoG; a met goal has none."""
    dogbo = [3] * 43 + [None] * 7  # runs 0-42 walk
    dog = [None] * 2 + [3] * 46 + [None] * 2  # runs 2-47: 2 only dogbo walked (0, 1), 5 only dog (43-47)
    parts = [
        cell("9d", "hardware", 0.6, claims.RECOMMENDED, dogbo, 20),
        cell("9d", "hardware", 0.6, "dog", dog, 20),
        cell("9d", "hardware", 0.0, "dog", early(47), 20),
        cell("5d", "hardware", 0.6, claims.RECOMMENDED, early(50), 20),
    ]
    g = claims.goals_table(pd.concat(parts, ignore_index=True)).set_index("setting")
    why = g.loc["9d, map hardware, ±60%", "why"]
    assert "no other method reaches it either (best: dog 92% (46/50) on runs 1-50)" in why
    assert "with no mismatch (±0 %) dog walks 94% (47/50) by trial 10" in why
    assert "below dog on runs 1-50: 2 runs only dogbo walked, 5 only dog (sign test p 0.45)" in why
    assert g.loc["5d, map hardware, ±60%", "why"] == ""


def test_wall_times_per_figure():
    df = pd.concat(
        [
            cell("5d", "hardware", 0.2, "se", early(1), 3, wall_s=3600.0),
            cell("5d", "hardware", 0.4, "se", early(1), 3, wall_s=1800.0),
        ]
    )
    df["figure"] = "2"
    w = claims.wall_times(df).iloc[0]
    assert (w.settings, w.total_h, w.longest_h) == (2, 1.5, 1.0)


def test_missing_columns_fail_clearly():
    with pytest.raises(ValueError, match="lack columns"):
        claims.Results(pd.DataFrame({"method": ["se"]}))
    with pytest.raises(ValueError, match=r"lack columns \['figure'\]"):
        claims.wall_times(cell("5d", "hardware", 0.2, "se", early(1), 3))


def test_the_page_is_written_from_the_tables(tmp_path):
    results = tmp_path / "results"
    (results / "figure2").mkdir(parents=True)
    for key, part in figure2().groupby("setting_key"):
        part.to_parquet(results / "figure2" / f"{key}.parquet")
    out = tmp_path / "docs" / "paper.md"
    out.parent.mkdir()
    res = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "paper.py"), "--results", str(results), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    text = out.read_text()
    assert "![Figure 2](../results/figure2/report.png)" in text and (results / "figure2" / "report.png").is_file()
    assert (
        "| 2 | 5-D: adjusted DoG finds walking controllers in < 10 trials up to ±60 % "
        "| walked by trial 10: ±20%: 96% (48/50)" in text
    )
    assert "No tables in `figure3/` yet." in text


def test_the_selection_rule_picks_the_candidate_with_most_runs_walked_in_the_stage1_cells():
    stage1 = {(c, s, p, t) for _, c, s, p, t in claims.STAGE1}
    walks = {"adjusted_dog": 40, "adjusted_dog[mismatch_space=phi]": 47, "adjusted_dog[learn_scale=True]": 46}
    parts = []
    for _, ctrl, sim, p, trial in claims.GOALS:
        parts.append(cell(ctrl, sim, p, "dog", early(45), trial))
        for m, k in walks.items():
            if (ctrl, sim, p, trial) not in stage1 and m != "adjusted_dog":
                continue  # the 50-D cells: only the reference protocol has them here
            k = 50 if (m == "adjusted_dog" and (ctrl, sim, p, trial) not in stage1) else k  # unscored
            k = 42 if (m == "adjusted_dog[mismatch_space=phi]" and ctrl == "9d") else k  # 3 below dog there
            parts.append(cell(ctrl, sim, p, m, early(k), trial))
    parts.append(cell("5d", "hardware", 0.6, "adjusted_dog[mismatch_mean=zero]", early(50), 10))  # one cell only
    t = claims.select_recommended(pd.concat(parts, ignore_index=True))
    # learn_scale walks 46 + 46 = 92 in the stage-1 cells, mismatch_space=phi 47 + 42 = 89 (and is
    # 3 below dog at 9-D: a goal missed is reported there, it does not filter)
    assert t.candidate.tolist()[0] == "adjusted_dog[learn_scale=True]" and t.chosen.tolist()[0]
    assert t.chosen.sum() == 1
    row = t.set_index("candidate").loc
    assert row["adjusted_dog[learn_scale=True]"].total == 92
    assert "(below dog/se)" in row["adjusted_dog[mismatch_space=phi]"]["9d hardware ±60% @10"]
    assert row["adjusted_dog[mismatch_space=phi]"].ranked  # below dog, still ranked
    assert np.isnan(row["adjusted_dog[mismatch_mean=zero]"].total)  # missing a stage-1 cell: not ranked
    assert row["adjusted_dog"].total == 40 * len(stage1)  # its 50-D cells (50/50) are shown, not scored
    assert row["adjusted_dog"]["50d hardware ±50% @20"] == "50/50"


def test_the_selection_script_reads_only_the_selection_draw(tmp_path):
    (tmp_path / "recommend").mkdir()
    (tmp_path / "figure2").mkdir()
    for ctrl_seed, k in ((claims.SELECTION_SEED, 44), (claims.CONFIRMATION_SEED, 50)):
        cell("5d", "hardware", 0.6, "adjusted_dog[mismatch_space=phi]", early(k), 20, seed=ctrl_seed).to_parquet(
            tmp_path / "recommend" / f"a{ctrl_seed}.parquet"
        )
    cell("5d", "hardware", 0.6, "dog", early(45), 20).to_parquet(tmp_path / "figure2" / "dog.parquet")
    res = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "recommend.py"), "--results", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    text = (tmp_path / "recommend" / "selection.md").read_text()
    assert "| adjusted_dog[mismatch_space=phi] | 44/50 |" in text  # not the confirmation draw's 50
    assert "No candidate has every stage-1 cell yet." in text  # the 9-D cell was not run


def test_markdown_writes_missing_numbers_as_a_dash():
    table = pd.DataFrame({"candidate": ["a", "b"], "total": [12.0, np.nan], "eligible": [True, False]})
    text = claims.markdown(table)
    assert "| a | 12.00 | True |" in text
    assert "| b | – | False |" in text and "nan" not in text


def test_paired_counts_the_robots_each_method_alone_walked():
    # runs 0-9 both walk, 10-14 only the candidate, 15-16 only DoG, the rest neither
    cand = [3] * 15 + [None] * 35
    dog = [3] * 10 + [None] * 5 + [4, 4] + [None] * 33
    df = pd.concat([cell("9d", "hardware", 0.6, "x", cand, 20), cell("9d", "hardware", 0.6, "dog", dog, 20)])
    r = claims.Results(df)
    won, lost, p = r.paired("9d", "hardware", 0.6, "x", "dog", 10)
    assert (won, lost) == (5, 2)
    assert p == pytest.approx(2 * (1 + 7 + 21) / 2**7)  # exact two-sided sign test of 5 vs 2
    assert r.paired("9d", "hardware", 0.6, "x", "dog", 2) == (0, 0, 1.0)  # nobody walked yet
    assert r.paired("9d", "hardware", 0.6, "x", "dog", 21) is None  # not run that far
    assert r.paired("9d", "hardware", 0.6, "x", "se", 10) is None  # no such setting
    table = claims.paired_table(df, ["x"], rivals=("dog",))
    assert table["9d hardware ±60% @10"].tolist() == ["5 / 2 (p 0.45)"]
