"""Scoring the blind benchmark: a row's verdict under today's location bars, its most confident
effect, whether it was located, the benchmark's numbers, its confusion matrix and figures."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dogbo.diagnose import pipeline as D  # noqa: E402
from dogbo.diagnose import twins  # noqa: E402

MIN_CONFIDENCE = 0.5  # an effect at or above this confidence is a confident name
ORACLE_GAIN = 0.01  # an oracle better than the nominal model by this held-out NRMSE shows its effect


def relocate(row: dict) -> dict:
    """A row's ``unexplained`` and ``verdict`` under the current location bars.

    Rows store the cells that were significant when they ran; the bars only ever rose since, and
    the z-score bar is unchanged, so today's significant cells are a subset that these stored
    cells determine. The fit and the named effects do not depend on the bars.
    """

    def keep(cells: list[dict]) -> list[dict]:
        pooled = {c["dof"] for c in cells if c["phase"] == "all" and c["excess"] > D.LOC_EXCESS_ALL}
        return [
            c
            for c in cells
            # where accepted terms, refuted on the held-out windows or weak, left a mismatch: no bar
            if c.get("refuted")
            or c.get("terms")
            or (c["dof"] in pooled and c["excess"] > (D.LOC_EXCESS_ALL if c["phase"] == "all" else D.LOC_EXCESS_PHASE))
        ]

    row = dict(row)
    row["unexplained"] = keep(row["unexplained"])
    located = keep(row["located"])
    named = [e for e in row["effects"] if e["confidence"] >= D.MIN_SHARE]
    if not named and not located and not row["unexplained"]:
        row["verdict"] = "no_mismatch"
    elif named and not row["unexplained"]:
        row["verdict"] = "named"
    elif named:
        row["verdict"] = "named_and_unexplained"
        # today's rule: beside located structure no name is stated above the cap (rows run
        # before it carry their uncapped confidences; the cap changes no name, verdict or cell)
        row["effects"] = [e | {"confidence": min(e["confidence"], D.UNEXPLAINED_CAP)} for e in row["effects"]]
    else:
        row["verdict"] = "unexplained"
        row["unexplained"] = row["unexplained"] or located
    return row


def _oracle_gain(row: dict) -> float:
    """How much the oracle improves the held-out one-step NRMSE on the nominal model's (0 if unknown)."""
    f = row["fit"]["heldout_one_step_nrmse"]
    return 0.0 if f.get("oracle") is None else float(f["before"] - f["oracle"])


def top_effect(row: dict) -> dict | None:
    eff = [e for e in row["effects"] if e["confidence"] >= MIN_CONFIDENCE]
    return max(eff, key=lambda e: e["confidence"]) if eff else None


def located(effect: dict, hidden: dict) -> bool:
    """The named target is the hidden one, or a body no recording can tell from it (an alias)."""
    return effect["target"] == hidden["target"] or hidden["target"] in effect.get("aliases", ())


def inert(row: dict) -> bool:
    """A twin whose hidden library effect changes nothing: the oracle's held-out one-step NRMSE is
    the nominal model's to rounding (e.g. ``frictionloss`` in a model with constraints disabled,
    the acrobot's: MuJoCo's friction loss is a constraint). Physically a clean twin."""
    f = row["fit"]["heldout_one_step_nrmse"]
    kind = row["hidden"]["kind"]
    return (
        kind not in ("clean", "backlash")
        and f.get("oracle") is not None
        and abs(f["oracle"] - f["before"]) <= 1e-9 * abs(f["before"])
    )


def score(rows: list[dict]) -> dict:
    """The benchmark's numbers (see docs/diagnosis.md for their definitions)."""
    rows = [relocate(r) for r in rows]
    dead = [r for r in rows if inert(r)]
    by = lambda k: [r for r in rows if r["hidden"]["kind"] == k and not inert(r)]  # noqa: E731
    clean = by("clean")
    out: dict = {"twins": len(rows)}
    out["false_positive_rate"] = (
        float(np.mean([r["verdict"] != "no_mismatch" for r in clean])) if clean else None,
        len(clean),
    )
    # twins whose hidden effect is inert are scored as clean twins, apart
    out["inert_twins"] = {
        "seeds": [r["seed"] for r in dead],
        "kinds": [r["hidden"]["kind"] for r in dead],
        "no_mismatch": sum(r["verdict"] == "no_mismatch" for r in dead),
    }
    classes = [k for k in twins.CLASSES if k not in ("clean", "backlash")]
    acc, loc, mag = {}, {}, {}
    errors = []
    for k in classes:
        rs = by(k)
        if not rs:
            continue
        hits = [(top_effect(r) or {}).get("kind") == k for r in rs]
        acc[k] = (float(np.mean(hits)), len(rs))
        right = [r for r, h in zip(rs, hits) if h]
        if right:
            loc[k] = (float(np.mean([located(top_effect(r), r["hidden"]) for r in right])), len(right))
            for r in right:
                e, hd = top_effect(r), r["hidden"]
                if not located(e, hd):
                    continue
                true = hd["value"] - hd["nominal"]
                fit = e["value"] - e["nominal"]
                errors.append(
                    {
                        "kind": k,
                        "error": abs(fit - true) / abs(true) if true else math.nan,
                        "in_interval": bool(e["interval"][0] <= hd["value"] <= e["interval"][1]),
                    }
                )
    out["class_accuracy"] = acc
    # the same over the twins whose effect the data can show: the oracle (the nominal model with
    # the true effect) fits the held-out data better than the nominal model by over ORACLE_GAIN
    shown = [r for k in classes for r in by(k) if _oracle_gain(r) > ORACLE_GAIN]
    out["class_accuracy_shown"] = (
        float(np.mean([(top_effect(r) or {}).get("kind") == r["hidden"]["kind"] for r in shown])) if shown else None,
        len(shown),
    )
    out["location_accuracy_given_class"] = loc
    errs = [e["error"] for e in errors if np.isfinite(e["error"])]
    out["median_magnitude_error"] = (float(np.median(errs)) if errs else None, len(errs))
    out["interval_coverage"] = (float(np.mean([e["in_interval"] for e in errors])) if errors else None, len(errors))
    for k in classes:
        ek = [e["error"] for e in errors if e["kind"] == k and np.isfinite(e["error"])]
        if ek:
            mag[k] = (float(np.median(ek)), len(ek))
    out["median_magnitude_error_by_class"] = mag
    timing = by("actuator_delay") + by("actuator_lag")
    told = [r for r in timing if (top_effect(r) or {}).get("kind") in ("actuator_delay", "actuator_lag")]
    out["delay_vs_lag"] = (
        float(np.mean([top_effect(r)["kind"] == r["hidden"]["kind"] for r in told])) if told else None,
        len(told),
    )
    gaps = []
    for r in rows:
        f = r["fit"]["heldout_one_step_nrmse"]
        if r["hidden"]["kind"] in ("clean", "backlash") or f["oracle"] is None:
            continue
        gap = f["before"] - f["oracle"]
        gaps.append((gap, f["before"] - f["after"]))
    if gaps:
        g = np.array(gaps)
        big = g[:, 0] > ORACLE_GAIN  # twins where the oracle is measurably better than the nominal model
        out["oracle_gap_closed"] = (float(g[big, 1].sum() / g[big, 0].sum()) if big.any() else None, int(big.sum()))
        out["oracle_gap_closed_median"] = (
            float(np.median(g[big, 1] / g[big, 0])) if big.any() else None,
            int(big.sum()),
        )
    bl = by("backlash")
    if bl:
        out["backlash_confident_wrong_name"] = (float(np.mean([top_effect(r) is not None for r in bl])), len(bl))
        out["backlash_named_at_0.8"] = (
            float(np.mean([any(e["confidence"] >= CONFIDENT for e in r["effects"]) for r in bl])),
            len(bl),
        )
        out["backlash_located_unexplained"] = (
            float(np.mean([any(u["dof"] == r["hidden"]["target"] for u in r["unexplained"]) for r in bl])),
            len(bl),
        )
    out["seconds_median"] = float(np.median([r["seconds"] for r in rows])) if rows else None
    out["seconds_worst"] = float(np.max([r["seconds"] for r in rows])) if rows else None
    out["calibration"] = calibration(rows)
    return out


CALIBRATION_BINS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0 + 1e-9)  # stated-confidence bins of the calibration table
CONFIDENT = 0.8  # the bar: of effects stated at this confidence or above, >= 90 % must be true


def true_effect(effect: dict, hidden: dict) -> bool:
    """A named effect is true when it has the hidden effect's kind and target (or an alias of it).

    Clean and backlash twins have no true effect; a dissipation rival (quadratic damping named for
    a viscous one) or a group target (``all``) for one joint's effect count as false."""
    return effect.get("physics", effect["kind"]) == hidden["kind"] and located(effect, hidden)


def calibration(rows: list[dict]) -> dict:
    """Stated confidence against observed correctness, over every named effect of ``rows``.

    ``bins``: per confidence bin ``[lo, hi)``: named effects, how many true, the share true, and
    the same for effects that are not their twin's most confident one (``secondary``);
    ``confident``: the share true of effects at confidence >= :data:`CONFIDENT` (the bar: >= 0.9).
    """
    effects = []
    for r in rows:
        named = [e for e in r["effects"] if e["confidence"] >= MIN_CONFIDENCE]
        top = max(named, key=lambda e: e["confidence"]) if named else None
        for e in named:
            effects.append((float(e["confidence"]), true_effect(e, r["hidden"]), e is not top))
    bins = []
    for lo, hi in zip(CALIBRATION_BINS[:-1], CALIBRATION_BINS[1:]):
        inb = [(t, sec) for c, t, sec in effects if lo <= c < hi]
        sec = [t for t, s in inb if s]
        bins.append(
            {
                "confidence": [lo, min(hi, 1.0)],
                "named": len(inb),
                "true": int(sum(t for t, _ in inb)),
                "share_true": float(np.mean([t for t, _ in inb])) if inb else None,
                "secondary": len(sec),
                "secondary_true": int(sum(sec)),
            }
        )
    conf = [t for c, t, _ in effects if c >= CONFIDENT]
    return {
        "bins": bins,
        "confident": (float(np.mean(conf)) if conf else None, len(conf)),
        "mean_stated_confident": float(np.mean([c for c, _, _ in effects if c >= CONFIDENT])) if conf else None,
    }


def calibration_table(cal: dict) -> str:
    """The calibration table as Markdown."""
    lines = ["| stated confidence | named | true | share true | of them secondary (true) |", "|---|---|---|---|---|"]
    for b in cal["bins"]:
        share = "—" if b["share_true"] is None else f"{100 * b['share_true']:.0f} %"
        lo, hi = b["confidence"]
        lines.append(
            f"| {lo:.1f}–{hi:.1f} | {b['named']} | {b['true']} | {share} | {b['secondary']} ({b['secondary_true']}) |"
        )
    share, n = cal["confident"]
    lines.append(f"| **≥ {CONFIDENT}** | {n} | | {'—' if share is None else f'{100 * share:.0f} %'} | |")
    return "\n".join(lines)


def confusion(rows: list[dict]) -> tuple[list[str], list[str], np.ndarray]:
    """Counts of hidden class (rows) x top named class (columns; ``none`` = nothing named)."""
    hidden = [k for k in twins.CLASSES if any(r["hidden"]["kind"] == k for r in rows)]
    named = [k for k in twins.CLASSES if k not in ("clean", "backlash")] + ["damping_quadratic", "none"]
    mat = np.zeros((len(hidden), len(named)), int)
    for r in rows:
        t = top_effect(r)
        col = named.index(t["kind"]) if t and t["kind"] in named else named.index("none")
        mat[hidden.index(r["hidden"]["kind"]), col] += 1
    return hidden, named, mat


def benchmark_figures(rows: list[dict], out: Path, name: str) -> None:
    """Confusion matrix and detection-limit curve of a benchmark's rows."""
    hidden, named, mat = confusion(rows)
    fig, ax = plt.subplots(figsize=(9, 5))
    ax.imshow(mat / np.maximum(mat.sum(1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for i in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            if mat[i, j]:
                ax.text(j, i, str(mat[i, j]), ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(named)), named, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(hidden)), hidden, fontsize=7)
    ax.set_xlabel("named (most confident effect)")
    ax.set_ylabel("hidden")
    ax.set_title(f"{name}: {len(rows)} twins", fontsize=9)
    fig.savefig(out / f"{name}_confusion.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4))
    kinds = sorted({r["hidden"]["kind"] for r in rows} - {"clean", "backlash"})
    for k in kinds:
        rs = sorted([r for r in rows if r["hidden"]["kind"] == k], key=lambda r: r["hidden"]["size"])
        size = np.array([r["hidden"]["size"] for r in rs])
        ok = np.array(
            [(top_effect(r) or {}).get("kind") == k and located(top_effect(r), r["hidden"]) for r in rs], float
        )
        ax.plot(size, ok + np.random.default_rng(0).uniform(-0.04, 0.04, len(ok)), "o", ms=4, label=k)
    ax.set_xscale("log")
    ax.set_xlabel("effect size (relative to its scale, see docs)")
    ax.set_ylabel("named correctly (class and target)")
    ax.set_yticks([0, 1], ["no", "yes"])
    ax.legend(fontsize=6, ncol=2)
    ax.set_title(f"{name}: detection limit", fontsize=9)
    fig.savefig(out / f"{name}_detection.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
