"""Aggregate BO results (tidy Parquet tables) into Figure-2-style plots and a markdown table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

GROUP = ["controller", "simulator", "perturbation"]
CHECKPOINTS = (10, 20, 50)


def load_results(root: str | Path) -> pd.DataFrame:
    """All result tables under ``root`` (recursively), concatenated."""
    files = sorted(Path(root).rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"no result tables (*.parquet) under {root}")
    df = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    missing = {"method", "run", "trial", "cost", "best_cost", "walked_so_far", *GROUP} - set(df.columns)
    if missing:
        raise ValueError(f"result tables lack columns {sorted(missing)}")
    if "variant" in df.columns:  # a method run with non-default options is its own line and row
        df["method"] = df["variant"].fillna(df["method"])
    df["method"] = _engine_label(df)
    return df


#: engine settings that are part of a line's label when they differ from the default
_ENGINE_DEFAULTS = {"refit_gate": True, "warm_start": False}


def _engine_label(df: pd.DataFrame) -> pd.Series:
    """``method`` with ``[refit_gate=False]`` (etc.) appended where a table left the engine's
    default, so a method run with and without the refit gate gives two lines, not one mixed one."""
    label = df["method"].astype(str)
    for field, default in _ENGINE_DEFAULTS.items():
        if field not in df.columns:
            continue
        off = df[field].notna() & (df[field].astype(bool) != default)
        if not off.any():
            continue
        tag = f"{field}={not default}"
        bracket = label.str.endswith("]")
        label = label.where(~(off & bracket), label.str[:-1] + "," + tag + "]")
        label = label.where(~(off & ~bracket), label + "[" + tag + "]")
    return label


def curves(df: pd.DataFrame) -> pd.DataFrame:
    """Per (setting, method, trial): mean best cost with a 95 % band, fraction of runs walked."""
    g = df.groupby(GROUP + ["method", "trial"])
    out = g.agg(mean_best_cost=("best_cost", "mean"), sd=("best_cost", "std"), n=("best_cost", "size"),
                walked_fraction=("walked_so_far", "mean")).reset_index()
    half = 1.96 * out["sd"].fillna(0.0) / np.sqrt(out["n"])
    out["lo"], out["hi"] = out["mean_best_cost"] - half, out["mean_best_cost"] + half
    return out


def trials_to_walk(df: pd.DataFrame) -> pd.DataFrame:
    """First trial at which each run walked (NaN if it never did)."""
    walked = df[df.walked_so_far].groupby(GROUP + ["method", "run"])["trial"].min()
    runs = df.groupby(GROUP + ["method", "run"])["trial"].max().rename("ntrials")
    return pd.concat([runs, walked.rename("first_walk")], axis=1).reset_index()


def summary_table(df: pd.DataFrame) -> pd.DataFrame:
    c = curves(df)
    t = trials_to_walk(df)
    rows = []
    for key, part in c.groupby(GROUP + ["method"]):
        row = dict(zip(GROUP + ["method"], key))
        row["runs"] = int(part["n"].max())
        for k in CHECKPOINTS:
            at = part[part.trial == k]
            row[f"walked@{k}"] = float(at.walked_fraction.iloc[0]) if len(at) else np.nan
        first = t[(t[GROUP + ["method"]] == pd.Series(row)[GROUP + ["method"]]).all(axis=1)]["first_walk"]
        row["median_trials_to_walk"] = float(first.fillna(np.inf).median())
        rows.append(row)
    return pd.DataFrame(rows)


def to_markdown(table: pd.DataFrame) -> str:
    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in table.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if isinstance(v, float):
                cells.append("never" if np.isinf(v) else ("–" if np.isnan(v) else
                             (f"{v:.0%}" if c.startswith("walked@") else f"{v:g}")))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(df: pd.DataFrame, path: str | Path) -> Path:
    """Best cost vs trial (mean, 95 % band) and fraction of runs walked vs trial, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = curves(df)
    settings = list(c.groupby(GROUP).groups)
    fig, axes = plt.subplots(2, len(settings), figsize=(4.6 * len(settings), 7), squeeze=False,
                             constrained_layout=True)
    for col, key in enumerate(settings):
        part = c[(c[GROUP] == pd.Series(dict(zip(GROUP, key)))).all(axis=1)]
        for method, m in part.groupby("method"):
            line, = axes[0, col].plot(m.trial, m.mean_best_cost, label=method)
            axes[0, col].fill_between(m.trial, m.lo, m.hi, color=line.get_color(), alpha=0.2, lw=0)
            axes[1, col].plot(m.trial, m.walked_fraction, color=line.get_color(), label=method)
        axes[0, col].axhline(50, color="0.5", lw=0.8, ls="--")
        axes[0, col].set_title("controller {}, map {}, ±{:.0%}".format(*key))
        axes[0, col].set_ylabel("best cost so far")
        axes[1, col].set_ylabel("fraction of runs walked")
        axes[1, col].set_xlabel("trial")
        axes[1, col].set_ylim(-0.02, 1.02)
        axes[0, col].legend(fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(root: str | Path, out: str | Path | None = None) -> tuple[Path, Path]:
    """Write ``report.png`` and ``report.md`` for the results under ``root``."""
    df = load_results(root)
    out = Path(out or root)
    out.mkdir(parents=True, exist_ok=True)
    fig = plot(df, out / "report.png")
    md = out / "report.md"
    text = "# BO results\n\n![best cost and walking fraction](report.png)\n\n" + to_markdown(summary_table(df))
    md.write_text(text)
    return fig, md
