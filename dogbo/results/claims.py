"""The paper's claims (SPEC §7), checked against result tables: every number recomputed from them.

:func:`claims_table` turns the Figure 2 and Figure 3 tables into one row per claim -- the
paper's statement, dogbo's numbers, reproduced or not and why -- and :func:`goals_table` checks
dogbo's recommended method against its goals on the selection draw (runs seeded 1-50, the
reference's) and the confirmation draw (runs seeded 101-150: ``first_run_seed=101``); a table's
draw is its first run seed. :func:`wall_times`
sums what each figure cost. ``scripts/paper.py`` writes them into docs/paper.md.

Reading of the paper's words, fixed here and printed beside every verdict:
- "finds walking controllers in < N trials": at least :data:`FINDS` of the runs walked (best
  cost < 50) by trial N;
- "better", "worse", "degrades": a difference of more than :data:`NOISE_RUNS` runs of the
  walked count, which is what another machine alone can change (docs/bo.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pandas as pd
from scipy.stats import binomtest

#: share of runs walked that counts as "finds walking controllers"
FINDS = 0.9
#: walked-count difference within noise (runs of a 50-run setting)
NOISE_RUNS = 2
#: the first run seed of the selection (runs 1-50) and of the confirmation (runs 101-150) draw
SELECTION_SEED, CONFIRMATION_SEED = 1, 101
#: the label of dogbo's recommended method in the result tables
RECOMMENDED = "dogbo"

REPRODUCED, NOT_REPRODUCED, NOT_RUN = "reproduced", "not reproduced", "not run yet"
#: the columns that tell a setting apart, with the method
SETTING = ["controller", "simulator", "perturbation", "method"]


class Results:
    """Walked counts of result tables (the concatenated Parquet tables of :mod:`dogbo.results.report`)."""

    def __init__(self, df: pd.DataFrame):
        need = {"controller", "simulator", "perturbation", "method", "run", "trial", "walked_so_far"}
        missing = need - set(df.columns)
        if missing:
            raise ValueError(f"result tables lack columns {sorted(missing)}")
        df = df.copy()
        df["perturbation"] = df["perturbation"].astype(float).round(6)
        if "seed" not in df.columns:  # no run seeds recorded: the reference's runs 1..n
            df["seed"] = df["run"] + SELECTION_SEED
        table = ["setting_key"] if "setting_key" in df.columns else [*SETTING, "setting_seed"]
        table = [c for c in table if c in df.columns]
        df["draw"] = df.groupby(table)["seed"].transform("min")
        self.df = df

    def setting(self, controller: str, simulator: str, perturbation: float, method: str, seed: int) -> pd.DataFrame:
        """The rows of one setting and draw (empty if it was not run)."""
        d = self.df
        return d[
            (d.controller == controller)
            & (d.simulator == simulator)
            & (d.perturbation == round(float(perturbation), 6))
            & (d.method == method)
            & (d.draw == seed)
        ]

    def walked(
        self, controller: str, simulator: str, perturbation: float, method: str, trial: int, seed: int = SELECTION_SEED
    ) -> tuple[int, int] | None:
        """(runs walked by ``trial``, runs) of one setting, or None if it was not run that far."""
        part = self.setting(controller, simulator, perturbation, method, seed)
        if part.empty or part.trial.max() < trial:
            return None
        at = part[part.trial == trial]
        return int(at.walked_so_far.sum()), int(at.run.nunique())

    def paired(
        self,
        controller: str,
        simulator: str,
        perturbation: float,
        method: str,
        rival: str,
        trial: int,
        seed: int = SELECTION_SEED,
    ) -> tuple[int, int, float] | None:
        """Run by run against ``rival`` on the same robots: (runs only ``method`` walked by ``trial``,
        runs only ``rival`` walked, two-sided exact sign-test p of that split), or None if either
        setting was not run that far."""
        a, b = (self.setting(controller, simulator, perturbation, m, seed) for m in (method, rival))
        if a.empty or b.empty or min(a.trial.max(), b.trial.max()) < trial:
            return None
        wa, wb = (x[x.trial == trial].set_index("run").walked_so_far.astype(bool) for x in (a, b))
        wa, wb = wa.align(wb, join="inner")
        won, lost = int((wa & ~wb).sum()), int((wb & ~wa).sum())
        p = 1.0 if won + lost == 0 else float(binomtest(won, won + lost).pvalue)
        return won, lost, p

    def walked_area(
        self, controller: str, simulator: str, perturbation: float, method: str, seed: int = SELECTION_SEED
    ) -> tuple[float, int] | None:
        """(mean over trials of the runs walked so far, runs): how early a method walks, in runs."""
        part = self.setting(controller, simulator, perturbation, method, seed)
        if part.empty:
            return None
        per_trial = part.groupby("trial").walked_so_far.sum()
        return float(per_trial.mean()), int(part.run.nunique())


def _pct(kn: tuple[int, int]) -> str:
    return f"{kn[0] / kn[1]:.0%} ({kn[0]}/{kn[1]})"


@dataclasses.dataclass(frozen=True)
class Verdict:
    status: str
    ours: str
    why: str = ""


@dataclasses.dataclass(frozen=True)
class Claim:
    figure: str
    paper: str  # the paper's statement (SPEC §7)
    check: Callable[[Results], Verdict]


def _finds(controller: str, method: str, perturbations: tuple[float, ...], trial: int) -> Callable[[Results], Verdict]:
    def check(r: Results) -> Verdict:
        got = {p: r.walked(controller, "hardware", p, method, trial) for p in perturbations}
        ours = "; ".join(f"±{p:.0%}: {_pct(kn)}" if kn else f"±{p:.0%}: –" for p, kn in got.items())
        ours = f"walked by trial {trial}: {ours}"
        if any(kn is None for kn in got.values()):
            return Verdict(NOT_RUN, ours)
        short = [f"±{p:.0%}" for p, (k, n) in got.items() if k < FINDS * n]
        if short:
            return Verdict(NOT_REPRODUCED, ours, f"under {FINDS:.0%} of the runs at {', '.join(short)}")
        return Verdict(REPRODUCED, ours)

    return check


def _se_deteriorates(r: Results) -> Verdict:
    p, trial = 0.6, 10
    five, nine = r.walked("5d", "hardware", p, "se", trial), r.walked("9d", "hardware", p, "se", trial)
    ours = f"SE walked by trial {trial} at ±60 %: 5-D {_pct(five) if five else '–'}, 9-D {_pct(nine) if nine else '–'}"
    if five is None or nine is None:
        return Verdict(NOT_RUN, ours)
    if nine[0] < five[0] - NOISE_RUNS:
        return Verdict(REPRODUCED, ours)
    return Verdict(NOT_REPRODUCED, ours, f"9-D is not more than {NOISE_RUNS} runs below 5-D")


def _no_degradation(r: Results) -> Verdict:
    cells = {"5d": ((0.2, 0.6), 10), "9d": ((0.2, 0.6), 10), "50d": ((0.2, 0.5), 20)}
    parts, worse, missing = [], [], False
    for ctrl, ((lo, hi), trial) in cells.items():
        a, b = (r.walked(ctrl, "hardware", p, "adjusted_dog", trial) for p in (lo, hi))
        if a is None or b is None:
            missing = True
            parts.append(f"{ctrl}: –")
            continue
        parts.append(f"{ctrl} by trial {trial}: ±{lo:.0%} {_pct(a)} → ±{hi:.0%} {_pct(b)}")
        if b[0] < a[0] - NOISE_RUNS:
            worse.append(ctrl)
    ours = "; ".join(parts)
    if worse:
        return Verdict(
            NOT_REPRODUCED, ours, f"more than {NOISE_RUNS} runs fewer at the largest error: {', '.join(worse)}"
        )
    return Verdict(NOT_RUN if missing else REPRODUCED, ours)


def _all_runs_under_modelling(r: Results) -> Verdict:
    got = {s: r.walked("50d", s, 0.0, "adjusted_dog", 50) for s in ("simple_gears", "no_boom")}
    ours = "walked by trial 50: " + "; ".join(f"{s} {_pct(kn) if kn else '–'}" for s, kn in got.items())
    short = [s for s, kn in got.items() if kn is not None and kn[0] < kn[1]]
    if short:  # one simulator short is enough: the claim is about both
        return Verdict(NOT_REPRODUCED, ours, f"not every run walked with {', '.join(short)}")
    return Verdict(NOT_RUN if any(kn is None for kn in got.values()) else REPRODUCED, ours)


def _efficient_when_small_suffers_when_large(method: str) -> Callable[[Results], Verdict]:
    def check(r: Results) -> Verdict:
        trial = 10
        sg, nb = (r.walked("50d", s, 0.0, method, trial) for s in ("simple_gears", "no_boom"))
        ours = f"walked by trial {trial}: simple_gears {_pct(sg) if sg else '–'}, no_boom {_pct(nb) if nb else '–'}"
        if sg is None or nb is None:
            return Verdict(NOT_RUN, ours)
        why = []
        if sg[0] < FINDS * sg[1]:
            why.append(f"under {FINDS:.0%} with simple_gears")
        if not nb[0] < sg[0] - NOISE_RUNS:
            why.append(f"no_boom not more than {NOISE_RUNS} runs below simple_gears")
        return Verdict(NOT_REPRODUCED, ours, "; ".join(why)) if why else Verdict(REPRODUCED, ours)

    return check


def _cost_prior_below_se(r: Results) -> Verdict:
    cp, se = (r.walked_area("50d", "no_boom", 0.0, m) for m in ("cost_prior", "se"))
    ours = "runs walked, mean over trials 1-50, no_boom: " + (
        f"cost prior {cp[0]:.1f}, SE {se[0]:.1f} of {se[1]}" if cp and se else "–"
    )
    if cp is None or se is None:
        return Verdict(NOT_RUN, ours)
    if cp[0] < se[0] - NOISE_RUNS:
        return Verdict(REPRODUCED, ours)
    return Verdict(NOT_REPRODUCED, ours, f"the cost prior is not more than {NOISE_RUNS} runs below SE")


CLAIMS = (
    Claim(
        "2",
        "5-D: adjusted DoG finds walking controllers in < 10 trials up to ±60 %",
        _finds("5d", "adjusted_dog", (0.2, 0.4, 0.6), 10),
    ),
    Claim(
        "2",
        "9-D: adjusted DoG finds walking controllers in < 10 trials up to ±60 %",
        _finds("9d", "adjusted_dog", (0.2, 0.4, 0.6), 10),
    ),
    Claim("2", "5-D: SE also finds walking controllers in < 10 trials", _finds("5d", "se", (0.2, 0.4, 0.6), 10)),
    Claim("2", "SE deteriorates from 5-D to 9-D", _se_deteriorates),
    Claim(
        "2",
        "50-D VNMC: adjusted DoG walks reliably in < 20 trials up to ±50 %",
        _finds("50d", "adjusted_dog", (0.2, 0.4, 0.5), 20),
    ),
    Claim("2", "adjusted DoG does not degrade as the perturbation grows", _no_degradation),
    Claim(
        "3", "adjusted DoG finds walkers in < 50 trials in all 50 runs under both simulators", _all_runs_under_modelling
    ),
    Claim(
        "3",
        "IT&E is very sample-efficient with simple gears, suffers with no boom",
        _efficient_when_small_suffers_when_large("ite"),
    ),
    Claim(
        "3",
        "the cost prior is very sample-efficient with simple gears, suffers with no boom",
        _efficient_when_small_suffers_when_large("cost_prior"),
    ),
    Claim("3", "with no boom the cost prior can do worse than plain SE", _cost_prior_below_se),
)


def claims_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per claim of :data:`CLAIMS`: figure, paper, ours, verdict, why."""
    r = Results(df)
    rows = []
    for c in CLAIMS:
        v = c.check(r)
        rows.append(dict(figure=c.figure, paper=c.paper, ours=v.ours, verdict=v.status, why=v.why))
    return pd.DataFrame(rows)


#: (figure, controller, simulator, perturbation, trial, rivals) of each goal of the recommended method
GOALS = (
    ("2", "5d", "hardware", 0.6, 10),
    ("2", "9d", "hardware", 0.6, 10),
    ("2", "50d", "hardware", 0.5, 20),
    ("3", "50d", "simple_gears", 0.0, 50),
    ("3", "50d", "no_boom", 0.0, 50),
)


def _why_short(r: Results, ctrl: str, sim: str, p: float, trial: int, method: str, goal: float, below: dict) -> str:
    """What the tables say about a missed goal: the best any method reached in the setting (per
    draw), what DoG reaches with no mismatch at all (Figure 2's ±0 % cell), and the run-by-run
    split against each rival the method fell below (sign test)."""
    parts, ceiling = [], []
    for label, seed in (("runs 1-50", SELECTION_SEED), ("runs 101-150", CONFIRMATION_SEED)):
        runs = r.df[(r.df.draw == seed)]
        methods = sorted(set(runs.method[(runs.controller == ctrl) & (runs.simulator == sim)]) - {method})
        got = {m: kn for m in methods if (kn := r.walked(ctrl, sim, p, m, trial, seed)) is not None}
        if got:
            best = max(got, key=lambda m: got[m][0])
            if got[best][0] < goal * got[best][1]:
                ceiling.append(f"{best} {_pct(got[best])} on {label}")
    if ceiling:
        parts.append("no other method reaches it either (best: " + ", ".join(ceiling) + ")")
    if sim == "hardware" and p > 0:
        clean = r.walked(ctrl, sim, 0.0, "dog", trial)
        if clean is not None:
            parts.append(f"with no mismatch (±0 %) dog walks {_pct(clean)} by trial {trial}")
    for (label, rival), seed in below.items():
        split = r.paired(ctrl, sim, p, method, rival, trial, seed)
        if split is not None:
            parts.append(
                f"below {rival} on {label}: {split[0]} runs only {method} walked, {split[1]} only {rival} "
                f"(sign test p {split[2]:.2f})"
            )
    return "; ".join(parts)


def goals_table(df: pd.DataFrame, method: str = RECOMMENDED) -> pd.DataFrame:
    """``method`` against its goals: ≥ 95 % walked by the cell's trial (every run under the
    under-modelled simulators) and never more than :data:`NOISE_RUNS` runs below ``dog`` or
    ``se`` there; on the selection and the confirmation seeds. The reference protocol's
    ``adjusted_dog`` is shown beside, not compared. ``why``, where a goal is missed on a draw:
    what the tables say about it (:func:`_why_short`)."""
    r = Results(df)
    rows = []
    for figure, ctrl, sim, p, trial in GOALS:
        goal = 1.0 if figure == "3" else 0.95
        row = dict(figure=figure, setting=f"{ctrl}, map {sim}, ±{p:.0%}", goal=f"≥ {goal:.0%} by trial {trial}")
        missed, fell_below = False, {}
        for label, runs, seed in (
            ("selection (runs 1-50)", "runs 1-50", SELECTION_SEED),
            ("confirmation (runs 101-150)", "runs 101-150", CONFIRMATION_SEED),
        ):
            own = r.walked(ctrl, sim, p, method, trial, seed)
            if own is None:
                row[label] = NOT_RUN
                continue
            rivals = {m: r.walked(ctrl, sim, p, m, trial, seed) for m in ("dog", "se", "adjusted_dog")}
            text = _pct(own) + (" ✓" if own[0] >= goal * own[1] else " ✗")
            below = [
                m for m, kn in rivals.items() if m != "adjusted_dog" and kn is not None and own[0] < kn[0] - NOISE_RUNS
            ]
            missed |= own[0] < goal * own[1] or bool(below)
            fell_below.update({(runs, m): seed for m in below})
            shown = [f"{m} {_pct(kn)}" for m, kn in rivals.items() if kn is not None]
            if shown:
                text += "; " + ", ".join(shown)
            if below:
                text += f" (below {', '.join(below)})"
            row[label] = text
        row["why"] = _why_short(r, ctrl, sim, p, trial, method, goal, fell_below) if missed else ""
        rows.append(row)
    return pd.DataFrame(rows)


def wall_times(df: pd.DataFrame) -> pd.DataFrame:
    """Per figure: settings, hours on one 2-core machine (settings one after another) and on a
    cluster with one job per setting (the longest setting)."""
    missing = {"wall_s", "figure"} - set(df.columns)
    if missing:
        raise ValueError(f"result tables lack columns {sorted(missing)} (figure: which figure a table belongs to)")
    keys = ["setting_key"] if "setting_key" in df.columns else SETTING
    per = df.groupby(keys).agg(wall_s=("wall_s", "first"), figure=("figure", "first")).reset_index()
    out = per.groupby("figure").agg(settings=("wall_s", "size"), total_h=("wall_s", "sum"), longest_h=("wall_s", "max"))
    out[["total_h", "longest_h"]] = out[["total_h", "longest_h"]] / 3600.0
    return out.reset_index()


def _cell(v) -> str:
    """A table cell: floats to 2 decimals, a missing number (NaN) as "–"."""
    if isinstance(v, float):
        return "–" if np.isnan(v) else f"{v:.2f}"
    return str(v)


def markdown(table: pd.DataFrame) -> str:
    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in table.iterrows():
        cells = [_cell(v).replace("|", "\\|") for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def paired_table(df: pd.DataFrame, candidates: list[str], rivals: tuple[str, ...] = ("dog", "se")) -> pd.DataFrame:
    """Each candidate against each rival run by run in the cells of :data:`GOALS` (selection draw):
    ``won / lost (p)`` — runs only the candidate walked by the cell's trial, runs only the rival
    walked, and the exact sign test of that split. Shows how much of a difference in runs walked
    the paired robots can tell from chance."""
    r = Results(df)
    rows = []
    for m in candidates:
        for rival in rivals:
            row: dict = dict(candidate=m, against=rival)
            for _, ctrl, sim, p, trial in GOALS:
                got = r.paired(ctrl, sim, p, m, rival, trial)
                row[f"{ctrl} {sim} ±{p:.0%} @{trial}"] = "–" if got is None else f"{got[0]} / {got[1]} (p {got[2]:.2f})"
            rows.append(row)
    return pd.DataFrame(rows)


#: the cells of :data:`GOALS` every candidate is run on (the cheap 5-D and 9-D cells): the rule
#: chooses there; the chosen one alone runs the 50-D cells, as ``dogbo`` in the figures
STAGE1 = GOALS[:2]


def select_recommended(df: pd.DataFrame, candidates: list[str] | None = None) -> pd.DataFrame:
    """The rule that chooses dogbo's recommended method, on the selection draw only.

    Candidates (default: every ``adjusted_dog`` variant in the tables, the reference protocol
    included) are scored by runs walked by each cell's trial on the cells of :data:`STAGE1`; a
    candidate missing one of them is not ranked. The chosen one has the most runs walked there in
    all, ties broken by the lower sum of mean best costs at the cells' trials. The goals (≥ 95 %
    walked, never more than :data:`NOISE_RUNS` runs below ``dog`` or ``se``) are not part of the
    rule: they are what the chosen method is measured against (:func:`goals_table`, on both draws),
    and a cell where a candidate is below ``dog`` or ``se`` is marked. The 50-D cells of
    :data:`GOALS` are shown where a candidate has them, unscored. Returns one row per candidate,
    best first, ``chosen`` marking the choice (none if no candidate has every stage-1 cell).
    """
    r = Results(df)
    if candidates is None:
        labels = r.df["method"].astype(str).unique()
        candidates = sorted(m for m in labels if m == "adjusted_dog" or m.startswith("adjusted_dog["))
    rows = []
    for m in candidates:
        row: dict = dict(candidate=m)
        total, cost, complete = 0, 0.0, True
        for goal in GOALS:
            _, ctrl, sim, p, trial = goal
            own = r.walked(ctrl, sim, p, m, trial)
            col = f"{ctrl} {sim} ±{p:.0%} @{trial}"
            if own is None:
                row[col] = "–"
                complete &= goal not in STAGE1
                continue
            rivals = [kn for kn in (r.walked(ctrl, sim, p, x, trial) for x in ("dog", "se")) if kn is not None]
            low = any(own[0] < kn[0] - NOISE_RUNS for kn in rivals)
            row[col] = f"{own[0]}/{own[1]}" + (" (below dog/se)" if low else "")
            if goal in STAGE1:
                total += own[0]
                part = r.setting(ctrl, sim, p, m, SELECTION_SEED)
                cost += float(part[part.trial == trial].best_cost.mean())
        row.update(total=total if complete else np.nan, cost=cost if complete else np.nan, ranked=complete)
        rows.append(row)
    out = pd.DataFrame(rows)
    if out.empty:
        return out
    out = out.sort_values(["ranked", "total", "cost"], ascending=[False, False, True], na_position="last")
    out["chosen"] = False
    if bool(out.iloc[0]["ranked"]):
        out.iloc[0, out.columns.get_loc("chosen")] = True
    return out.reset_index(drop=True)
