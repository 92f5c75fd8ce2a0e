"""Aggregate BO results (tidy Parquet tables) into Figure-2-style plots and a markdown table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

GROUP = ["controller", "simulator", "perturbation"]
CHECKPOINTS = (5, 10, 20, 50)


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


#: the band around each mean best-cost curve
BAND = "95 % bootstrap interval of the mean over runs"
BOOTSTRAP_SAMPLES = 2000


def mean_interval(
    values: np.ndarray, level: float = 0.95, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``values``, clipped to their range.

    A normal interval (mean ± 1.96 sd/√n) of costs piled up at 0 with a few falls near 100
    reaches below 0; the bootstrap's resampled means stay inside the sample's range. Seeded, so
    a report is the same each time it is drawn.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return np.nan, np.nan
    if len(v) == 1 or v.min() == v.max():
        return float(v.mean()), float(v.mean())
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (samples, len(v)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(np.clip(lo, v.min(), v.max())), float(np.clip(hi, v.min(), v.max()))


def curves(df: pd.DataFrame) -> pd.DataFrame:
    """Per (setting, method, trial): mean best cost with its band (:data:`BAND`), fraction of runs walked."""
    g = df.groupby(GROUP + ["method", "trial"])
    out = g.agg(
        mean_best_cost=("best_cost", "mean"),
        sd=("best_cost", "std"),
        n=("best_cost", "size"),
        walked_fraction=("walked_so_far", "mean"),
    ).reset_index()
    bands = [mean_interval(part.to_numpy()) for _, part in g["best_cost"]]
    out["lo"], out["hi"] = np.array(bands).reshape(-1, 2).T if bands else ([], [])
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
                cells.append(
                    "never"
                    if np.isinf(v)
                    else ("–" if np.isnan(v) else (f"{v:.0%}" if c.startswith("walked@") else f"{v:g}"))
                )
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: line styles per method, in the order of the sorted method names: colour, dash and a hollow
#: marker each, so lines that lie on top of each other stay visible
COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
    "tab:olive",
    "tab:cyan",
)
DASHES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "*")


def styles(methods) -> dict[str, dict]:
    """Matplotlib line properties per method, the same in every panel and column. The solid line
    is the widest and drawn first, each later one narrower and above it, so where lines coincide
    every one of them still shows (a dotted line on a dashed on a solid one)."""
    return {
        m: dict(
            color=COLORS[i % len(COLORS)],
            ls=DASHES[i % len(DASHES)],
            marker=MARKERS[i % len(MARKERS)],
            mfc="white",
            ms=5,
            lw=2.6 - 0.4 * (i % len(DASHES)),
            zorder=2 + i,
        )
        for i, m in enumerate(sorted(set(methods)))
    }


def walked_interval(k: np.ndarray, n: np.ndarray, z: float = 1.96) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (95 %) of a fraction of ``k`` of ``n`` runs that walked: unlike the
    normal interval it stays inside [0, 1] and is not empty at 0 % or 100 %."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


#: the label suffix and the style of a "no mismatch" line (the method on unperturbed hardware),
#: drawn in every panel of its controller as the paper draws it
NO_MISMATCH = ", no mismatch"
NO_MISMATCH_STYLE = dict(color="black", ls=(0, (1, 1.5)), marker="", lw=1.4, zorder=30)


def _dimension(controller: str) -> tuple[int, str]:
    digits = "".join(ch for ch in str(controller) if ch.isdigit())
    return (int(digits) if digits else 0, str(controller))


#: the simulators' panels left to right as the paper draws them: the most faithful first
LEVEL_ORDER = ("hardware", "simple_gears", "no_boom")


def _panel_order(setting: tuple) -> tuple:
    """Sort key of a (controller, simulator, perturbation) setting: :data:`LEVEL_ORDER`, then any
    other simulator by name; then the perturbation."""
    _, sim, p = setting
    rank = LEVEL_ORDER.index(sim) if sim in LEVEL_ORDER else len(LEVEL_ORDER)
    return (rank, str(sim), p)


def layout(c: pd.DataFrame) -> tuple[list[str], dict[str, list[tuple]], dict[str, list[tuple]]]:
    """The paper's layout of :func:`curves`: controllers (rows, by dimension), each one's panels
    (columns: its (simulator, perturbation) settings) and its "no mismatch" settings -- those on
    ``hardware`` at perturbation 0 when the controller also has perturbed settings -- which are
    drawn in each of its panels instead of a panel of their own."""
    controllers = sorted(c["controller"].unique(), key=_dimension)
    panels, overlays = {}, {}
    for ctrl in controllers:
        settings = sorted(
            {tuple(k) for k in c.loc[c.controller == ctrl, GROUP].itertuples(index=False)}, key=_panel_order
        )
        perturbed = any(p > 0 for _, _, p in settings)
        overlays[ctrl] = [k for k in settings if perturbed and k[2] == 0 and k[1] == "hardware"]
        panels[ctrl] = [k for k in settings if k not in overlays[ctrl]]
    return controllers, panels, overlays


def figure(df: pd.DataFrame):
    """The paper's figure of BO results: per controller (rows, by dimension) a row of best cost vs
    trial (mean over runs and its band, :data:`BAND`) above a row of the fraction of runs walked
    vs trial (with its Wilson 95 % interval); one column per (map level, perturbation), one line per
    method. A method run on unperturbed hardware beside perturbed settings is the "no mismatch"
    line of each of its controller's panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    c = curves(df)
    controllers, panels, overlays = layout(c)
    ncols = max(len(v) for v in panels.values())
    nrows = 2 * len(controllers)
    style = styles(c["method"])
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.75 * nrows), squeeze=False, constrained_layout=True)

    def select(key):
        return c[(c[GROUP] == pd.Series(dict(zip(GROUP, key)))).all(axis=1)]

    for r, ctrl in enumerate(controllers):
        for col in range(len(panels[ctrl]), ncols):
            axes[2 * r, col].set_visible(False)
            axes[2 * r + 1, col].set_visible(False)
        refs = pd.concat([select(k) for k in overlays[ctrl]]) if overlays[ctrl] else None
        for col, key in enumerate(panels[ctrl]):
            part = select(key)
            top, bottom = axes[2 * r, col], axes[2 * r + 1, col]
            ntrials = int(part.trial.max())
            every = max(1, ntrials // 10)
            for k, (method, m) in enumerate(part.groupby("method")):
                st = style[method]
                # bands below every line; markers offset per method, so coinciding lines show each one's
                top.fill_between(m.trial, m.lo, m.hi, color=st["color"], alpha=0.12, lw=0, zorder=1)
                lo, hi = walked_interval(np.round(m.walked_fraction * m.n), m.n)
                bottom.fill_between(m.trial, lo, hi, color=st["color"], alpha=0.10, lw=0, zorder=1)
                marks = dict(markevery=(k % every, every)) if every > 1 else {}
                for ax, y in ((top, m.mean_best_cost), (bottom, m.walked_fraction)):
                    ax.plot(m.trial, y, label=method, **st, **marks)
            if refs is not None:
                for method, m in refs.groupby("method"):
                    m = m[m.trial <= ntrials]
                    for ax, y in ((top, m.mean_best_cost), (bottom, m.walked_fraction)):
                        ax.plot(m.trial, y, label=method + NO_MISMATCH, **NO_MISMATCH_STYLE)
            top.axhline(50, color="0.5", lw=0.8, ls=(0, (4, 3)), zorder=0, label="walks below 50")
            top.set_title("controller {}, map {}, ±{:.0%}".format(*key))
            top.set_ylabel("best cost so far (mean over runs)")
            runs = int(part["n"].max())
            top.legend(
                fontsize=8, title=f"band: 95 % bootstrap interval\nof the mean over {runs} runs", title_fontsize=8
            )
            bottom.set_ylabel("fraction of runs walked")
            bottom.set_ylim(-0.02, 1.02)
            bottom.legend(fontsize=8, loc="lower right", title="band: Wilson 95 % interval", title_fontsize=8)
            for ax in (top, bottom):
                ax.xaxis.set_major_locator(MaxNLocator(integer=True))
                ax.set_xlim(0.5, ntrials + 0.5)
                ax.set_xlabel("trial")
                ax.grid(alpha=0.25, lw=0.5)
    return fig


def plot(df: pd.DataFrame, path: str | Path) -> Path:
    """:func:`figure`, saved to ``path``."""
    import matplotlib.pyplot as plt

    fig = figure(df)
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
    text = (
        "# BO results\n\n![best cost and walking fraction](report.png)\n\n"
        f"Best cost: mean over runs; band: {BAND}.\n\n" + to_markdown(summary_table(df))
    )
    md.write_text(text)
    return fig, md
