import numpy as np
import pandas as pd
import pytest

from dogbo.apps import report as report_app
from dogbo.results import report


def fake_results(tmp_path):
    rows = []
    for method, walk_at in (("se", 8), ("adjusted_dog", 3)):
        for run in range(4):
            first = walk_at + run  # run r walks first at trial walk_at + r
            for trial in range(1, 13):
                cost = 20.0 if trial >= first else 99.0 - trial
                rows.append(
                    dict(
                        method=method,
                        run=run,
                        trial=trial,
                        cost=cost,
                        controller="5d",
                        simulator="hardware",
                        perturbation=0.6,
                    )
                )
    df = pd.DataFrame(rows)
    df["best_cost"] = df.groupby(["method", "run"]).cost.cummin()
    df["walked_so_far"] = df.best_cost < 50
    for method, part in df.groupby("method"):
        part.to_parquet(tmp_path / f"{method}.parquet")
    return df


def test_summary_numbers(tmp_path):
    df = fake_results(tmp_path)
    table = report.summary_table(report.load_results(tmp_path)).set_index("method")
    # se: runs walk first at trials 8, 9, 10, 11 -> 3/4 by trial 10; median 9.5
    assert table.loc["se", "walked@10"] == pytest.approx(0.75)
    assert table.loc["se", "median_trials_to_walk"] == pytest.approx(9.5)
    assert table.loc["adjusted_dog", "walked@10"] == pytest.approx(1.0)
    assert np.isnan(table.loc["se", "walked@20"])  # only 12 trials
    c = report.curves(df)
    first = c[(c.method == "se") & (c.trial == 1)].iloc[0]
    assert first.mean_best_cost == pytest.approx(98.0) and first.lo == pytest.approx(98.0)


def test_cli_writes_figure_and_table(tmp_path, capsys):
    fake_results(tmp_path)
    report_app.main([str(tmp_path)])
    assert (tmp_path / "report.png").stat().st_size > 10_000
    text = (tmp_path / "report.md").read_text()
    assert "walked@10" in text and "adjusted_dog" in text and "75%" in text


def test_no_results(tmp_path):
    with pytest.raises(FileNotFoundError, match="no result tables"):
        report.load_results(tmp_path)


def test_variants_of_one_method_are_reported_apart(tmp_path):
    df = fake_results(tmp_path)
    variant = df[df.method == "adjusted_dog"].copy()
    variant["cost"] = 99.0  # never walks
    variant["best_cost"], variant["walked_so_far"] = 99.0, False
    variant["variant"] = "adjusted_dog[mismatch_space=phi]"
    variant.to_parquet(tmp_path / "variant.parquet")
    table = report.summary_table(report.load_results(tmp_path)).set_index("method")
    assert table.loc["adjusted_dog", "walked@10"] == pytest.approx(1.0)  # tables without the column
    assert table.loc["adjusted_dog[mismatch_space=phi]", "walked@10"] == 0.0
    assert table.loc["adjusted_dog[mismatch_space=phi]", "runs"] == 4


def test_method_label_names_the_options_that_differ_from_the_defaults():
    from dogbo.experiment import method_label

    defaults = {"episode_ratio": 5 / 30, "scale": 10.0, "learn_scale": False}
    assert method_label("adjusted_dog", defaults) == "adjusted_dog"
    assert (
        method_label("adjusted_dog", {**defaults, "mismatch_space": "phi", "learn_scale": True})
        == "adjusted_dog[learn_scale=True,mismatch_space=phi]"
    )


def test_a_setting_off_the_engine_defaults_is_its_own_line(tmp_path):
    df = fake_results(tmp_path)
    for name, gate, variant in (
        ("gated", True, "dog"),
        ("ungated", False, "dog"),
        ("ungated_phi", False, "dog[mismatch_space=phi]"),
    ):
        part = df[df.method == "adjusted_dog"].copy()
        part["method"], part["variant"], part["refit_gate"] = "dog", variant, gate
        if not gate:  # the ungated runs never walk
            part["best_cost"], part["walked_so_far"] = 99.0, False
        part.to_parquet(tmp_path / f"{name}.parquet")
    table = report.summary_table(report.load_results(tmp_path)).set_index("method")
    assert table.loc["dog", "walked@10"] == pytest.approx(1.0)
    assert table.loc["dog[refit_gate=False]", "walked@10"] == 0.0
    assert table.loc["dog[mismatch_space=phi,refit_gate=False]", "runs"] == 4
    assert table.loc["se", "walked@10"] == pytest.approx(0.75)  # a table without the column


def skewed_results(ntrials):
    """19 runs of each method walk at once (cost 0), one never does (99): a mean with a long tail."""
    rows = [
        dict(
            method=method,
            run=run,
            trial=trial,
            cost=99.0 if run == 0 else 0.0,
            controller="5d",
            simulator="hardware",
            perturbation=0.6,
        )
        for method in ("se", "dog", "adjusted_dog")
        for run in range(20)
        for trial in range(1, ntrials + 1)
    ]
    df = pd.DataFrame(rows)
    df["best_cost"] = df.cost
    df["walked_so_far"] = df.best_cost < 50
    return df


def test_the_band_stays_inside_the_range_of_the_costs():
    df = skewed_results(5)  # mean 4.95, sd 22.1: mean - 1.96 sd / sqrt(20) = -4.7
    c = report.curves(df)
    assert (c.lo >= df.best_cost.min()).all() and (c.hi <= df.best_cost.max()).all()
    assert (c.lo <= c.mean_best_cost).all() and (c.mean_best_cost <= c.hi).all() and (c.hi > c.lo).all()
    fig = report.figure(df)
    bands = [p.vertices[:, 1] for coll in fig.axes[0].collections for p in coll.get_paths()]
    assert bands and all(((b >= 0.0) & (b <= 99.0)).all() for b in bands)
    assert report.curves(df).equals(c)  # seeded: the same band each time


def test_mean_interval():
    assert report.mean_interval(np.array([3.0, 3.0, 3.0])) == (3.0, 3.0)
    assert report.mean_interval(np.array([7.0])) == (7.0, 7.0)
    lo, hi = report.mean_interval(np.r_[np.zeros(40), 100.0 * np.ones(10)])
    assert 0.0 < lo < 20.0 < hi < 100.0 and hi - lo == pytest.approx(2 * 1.96 * 40 / np.sqrt(50), rel=0.25)


@pytest.mark.parametrize("ntrials", [3, 5, 20])
def test_trial_ticks_are_integers_and_every_panel_has_a_legend(tmp_path, ntrials):
    fig = report.figure(skewed_results(ntrials))
    assert len(fig.axes) == 2
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        ticks = [t for t in ax.get_xticks() if lo <= t <= hi]
        assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks), ticks
        legend = ax.get_legend()
        assert legend is not None and {t.get_text() for t in legend.get_texts()} >= {"se", "dog", "adjusted_dog"}
    assert "95 % bootstrap interval" in fig.axes[0].get_legend().get_title().get_text()


def test_methods_keep_distinct_styles_in_both_panels():
    fig = report.figure(skewed_results(5))
    for ax in fig.axes:
        lines = {ln.get_label(): ln for ln in ax.get_lines() if not ln.get_label().startswith("walks")}
        assert len({(ln.get_linestyle(), ln.get_marker()) for ln in lines.values()}) == len(lines) == 3
    top, bottom = ({ln.get_label(): (ln.get_color(), ln.get_linestyle()) for ln in ax.get_lines()} for ax in fig.axes)
    assert all(bottom[m] == top[m] for m in bottom)


def grid_results(cells, methods=("se", "dog"), ntrials=4, runs=3):
    """Results of every (controller, simulator, perturbation) cell and method; run r walks at trial r + 1."""
    rows = [
        dict(method=m, run=r, trial=t, cost=20.0 if t > r else 90.0, controller=c, simulator=s, perturbation=p)
        for c, s, p in cells
        for m in methods
        for r in range(runs)
        for t in range(1, ntrials + 1)
    ]
    df = pd.DataFrame(rows)
    df["best_cost"] = df.cost
    df["walked_so_far"] = df.best_cost < 50
    return df


def test_figure2_layout_rows_per_controller_and_the_no_mismatch_line_in_each_panel():
    cells = [(c, "hardware", p) for c in ("9d", "5d") for p in (0.2, 0.6)] + [("5d", "hardware", 0.0)]
    df = pd.concat([grid_results(cells[:4]), grid_results(cells[4:], methods=("dog",))])
    fig = report.figure(df)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 8  # 2 controllers x (cost, walked) rows x 2 perturbations
    titles = [ax.get_title() for ax in axes if ax.get_title()]
    assert titles[0].startswith("controller 5d") and titles[-1].startswith("controller 9d")  # by dimension
    assert not any("±0%" in t for t in titles)  # the unperturbed setting has no panel of its own
    for ax in axes:
        labels = {ln.get_label() for ln in ax.get_lines()}
        assert {"se", "dog"} <= labels
        assert ("dog" + report.NO_MISMATCH in labels) == ax.get_title().startswith(
            "controller 5d"
        ) or not ax.get_title()
    five_d_walked = fig.axes[2]  # second row: the 5-D walked fractions
    assert "dog" + report.NO_MISMATCH in {ln.get_label() for ln in five_d_walked.get_lines()}


def test_figure3_layout_one_panel_per_map_level_the_most_faithful_first():
    fig = report.figure(grid_results([("50d", "no_boom", 0.0), ("50d", "simple_gears", 0.0)]))
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert len(fig.axes) == 4 and titles == [  # as the paper: simple gears, then no boom
        "controller 50d, map simple_gears, ±0%",
        "controller 50d, map no_boom, ±0%",
    ]
    _, panels, _ = report.layout(grid_results([("5d", "my_level", 0.0), ("5d", "hardware", 0.2)]))
    assert [k[1] for k in panels["5d"]] == ["hardware", "my_level"]  # levels it does not know go last


def test_walked_interval_is_a_wilson_interval():
    lo, hi = report.walked_interval(np.array([0, 25, 50]), np.array([50, 50, 50]))
    assert lo[0] == 0.0 and 0.0 < hi[0] < 0.1  # not empty at 0 %
    assert lo[1] == pytest.approx(0.366, abs=0.002) and hi[1] == pytest.approx(0.634, abs=0.002)
    assert hi[2] == 1.0 and 0.9 < lo[2] < 1.0
