"""Write docs/paper.md: the paper's Figures 2 and 3 as dogbo measures them, its claims checked.

    python scripts/paper.py                       # from docs/results/figure2, figure3 and confirm
    python scripts/paper.py --results R --out P   # other tables, another page

Every number on the page is recomputed here from the Parquet tables (:mod:`dogbo.results.claims`);
nothing is typed. Each figure's directory gets its report.png and report.md (dogbo-report).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pandas as pd
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from dogbo.results import claims, report
from hydra_plugins.dogbo_grids.grids_sweeper import grid_jobs

REPO = Path(__file__).resolve().parents[1]

HEADER = """# The paper's Figures 2 and 3 on dogbo

This page is written by `python scripts/paper.py` from the result tables in
`docs/results/figure2/` and `docs/results/figure3/` (one Parquet table per setting, every run
and trial); do not edit it by hand. A cell not run yet shows as "not run yet".

Regenerate a figure (resumable: the same command again continues where it stopped):

```text
dogbo-run -m +experiment=figure2 results_dir=docs/results/figure2
dogbo-run -m +experiment=figure3 results_dir=docs/results/figure3
dogbo-run -m +experiment=confirm results_dir=docs/results/confirm   # runs 101-150 of the goals' cells
python scripts/paper.py
```

Locally in parallel: `hydra/launcher=joblib hydra.launcher.n_jobs=2 nthread=1`; on a SLURM
cluster: `hydra/launcher=submitit_slurm` (one job per setting). One panel only:
`+hydra.sweeper.where.controller=5d`.
"""


def load(directory: Path, figure: str) -> pd.DataFrame | None:
    if not directory.is_dir() or not any(directory.glob("*.parquet")):
        return None
    df = report.load_results(directory)
    df["figure"] = figure
    return df


def planned_settings(figure: str) -> int:
    """How many settings ``+experiment=figureN`` runs (its grids' jobs)."""
    conf = OmegaConf.load(REPO / "conf" / "experiment" / f"figure{figure}.yaml")
    grids = OmegaConf.to_container(conf.hydra.sweeper.grids)
    return len(grid_jobs(OverridesParser.create(), grids, []))


def page(results: Path, out_dir: Path) -> str:
    """The page's Markdown; figures are linked relative to ``out_dir``."""
    frames = {f: load(results / f"figure{f}", f) for f in ("2", "3")}
    done = {
        f: 0 if df is None else df.groupby(["setting_key"] if "setting_key" in df else claims.SETTING).ngroups
        for f, df in frames.items()
    }
    tables = [df for df in frames.values() if df is not None]
    verdicts = claims.claims_table(pd.concat(tables, ignore_index=True)).verdict if tables else pd.Series(dtype=str)
    counts = {v: int((verdicts == v).sum()) for v in (claims.REPRODUCED, claims.NOT_REPRODUCED)}
    counts[claims.NOT_RUN] = len(claims.CLAIMS) - sum(counts.values())
    answer = (
        f"**So far:** of the paper's {len(claims.CLAIMS)} claims, {counts[claims.REPRODUCED]} "
        f"{'is' if counts[claims.REPRODUCED] == 1 else 'are'} reproduced, "
        f"{counts[claims.NOT_REPRODUCED]} {'is' if counts[claims.NOT_REPRODUCED] == 1 else 'are'} not and "
        f"{counts[claims.NOT_RUN]} wait{'s' if counts[claims.NOT_RUN] == 1 else ''} for cells "
        f"not run yet; {done['2']} of Figure 2's {planned_settings('2')} settings and "
        f"{done['3']} of Figure 3's {planned_settings('3')} are run.\n"
    )
    parts = [HEADER.replace("\n\nThis page", "\n\n" + answer + "\nThis page", 1)]
    for f, df in frames.items():
        parts.append(f"\n## Figure {f}\n")
        if df is None:
            parts.append(f"\nNo tables in `figure{f}/` yet.\n")
            continue
        fig, md = report.report(results / f"figure{f}")
        rel = Path(os.path.relpath(fig.resolve(), out_dir.resolve()))
        parts.append(f"\n![Figure {f}]({rel})\n\n")
        parts.append(report.to_markdown(report.summary_table(df)))
    if not tables:
        return "".join(parts)
    df = pd.concat(tables, ignore_index=True)
    confirm = load(results / "confirm", "confirm")  # the confirmation draw: goals and wall time only
    everything = df if confirm is None else pd.concat([df, confirm], ignore_index=True)
    parts.append(
        "\n## The paper's claims (SPEC §7)\n\n"
        f'"Finds walking controllers in < N trials" is read as ≥ {claims.FINDS:.0%} of the runs walked by '
        f"trial N; a difference counts when it exceeds {claims.NOISE_RUNS} runs of the walked count "
        "(what another machine alone can change). Selection draw (runs 1-50).\n\n"
    )
    parts.append(claims.markdown(claims.claims_table(df)))
    parts.append(
        f"\n## dogbo's recommended method (`{claims.RECOMMENDED}`) against its goals\n\n"
        "Chosen on runs 1-50 (docs/results/recommend/selection.md), confirmed on runs 101-150 "
        "(`confirm/`, never used to choose or tune); beside it `dog`, `se` and the reference protocol's "
        f"`adjusted_dog` in the same setting and draw, ✗ where the goal is missed, and where it is more "
        f"than {claims.NOISE_RUNS} runs below `dog` or `se`. `why`, where a goal is missed: the best any "
        "other method reached in the setting, what DoG reaches there with no mismatch at all, and the "
        "run-by-run split against the rival it fell below. The goals were reported, not tuned to.\n\n"
    )
    parts.append(claims.markdown(claims.goals_table(everything)))
    parts.append("\n## What the figures cost\n\nWall time of the settings in the tables, as measured:\n\n")
    parts.append(claims.markdown(claims.wall_times(everything)))
    parts.append(
        "\n`total_h`: one 2-core machine running the settings one after another; `longest_h`: a cluster with "
        "one job per setting.\n"
    )
    return "".join(parts)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=REPO / "docs" / "results", help="holds figure2/ and figure3/")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "paper.md")
    args = ap.parse_args(argv)
    text = page(args.results, args.out.parent)
    tmp = args.out.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
