"""Write docs/diagnosis.md's generality and calibration tables from the benchmark's rows.

    python scripts/diagnosis_tables.py            # print the tables
    python scripts/diagnosis_tables.py --write    # replace them in docs/diagnosis.md

Every number is recomputed from the JSONL rows in docs/results/diagnosis (development split),
docs/results/diagnosis/dev2 to dev9 (splits read after their runs, pooled) and
docs/results/diagnosis/untouched (the split fixed in ``benchmark.UNTOUCHED_FIRST_SEED``), with
``dogbo.diagnose.scoring.score``.
A twin without a row is a crash (the benchmark writes a row for every diagnosis that ends).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from dogbo.diagnose import benchmark as B
from dogbo.diagnose import scoring

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "diagnosis"
DOC = ROOT / "docs" / "diagnosis.md"
MODELS = {"hopper": B.GROUND_CYCLE, "cheetah_anon": B.GROUND_CYCLE, "acrobot": B.NO_GROUND_CYCLE}
# split: its folders (rows pooled) and each folder's cycles per model; dev2 to dev9 were each scored
# once as the untouched split, then read
SPLITS = {
    "dev": (("",), 3),
    "dev2–dev9": (("dev2", "dev3", "dev4", "dev5", "dev6", "dev7", "dev8", "dev9"), 1),
    "untouched": (("untouched",), 1),
}
CLASSES = [k for k in B.twins.CLASSES if k not in ("clean", "backlash")]
BEGIN, END = "<!-- generality-tables: begin -->", "<!-- generality-tables: end -->"


def _frac(share, n) -> str:
    return "—" if not n else f"{round(share * n)} / {n}"


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f} %" if x < 0.1 else f"{100 * x:.0f} %"


def column(model: str, split: str) -> tuple[dict, list[dict], int] | None:
    folders, cycles = SPLITS[split]
    paths = [RESULTS / folder / f"{model}_classes.jsonl" for folder in folders]
    paths = [p for p in paths if p.exists()]
    if not paths:
        return None
    rows = [r for p in paths for r in B.load(p)]
    return scoring.score(rows), rows, len(MODELS[model]) * cycles * len(paths)


def cells(model: str, split: str) -> dict[str, str]:
    got = column(model, split)
    if got is None:
        return {}
    s, rows, expected = got
    cycle = MODELS[model]
    inert = s["inert_twins"]
    fpr, n_clean = s["false_positive_rate"]
    out = {
        "twins": str(len(rows)),
        "clean twins called `no_mismatch`": _frac(1.0 - (fpr or 0.0), n_clean)
        + (f" + {inert['no_mismatch']} / {len(inert['seeds'])} inert" if inert["seeds"] else ""),
        "crashes (twins without a row)": str(max(expected - len(rows), 0)),
    }
    for k in CLASSES:
        if k not in cycle:
            out[f"class right: {k}"] = "—"
        elif k in s["class_accuracy"]:
            out[f"class right: {k}"] = _frac(*s["class_accuracy"][k])
        else:
            out[f"class right: {k}"] = "inert" if k in inert["kinds"] else "—"
    shown, n_shown = s["class_accuracy_shown"]
    out["class right, every class, where the oracle gains > 0.01"] = _frac(shown or 0.0, n_shown)
    loc = s["location_accuracy_given_class"].values()
    n_loc = sum(n for _, n in loc)
    out["location, when the class is right"] = _frac(sum(a * n for a, n in loc) / n_loc if n_loc else 0, n_loc)
    out["median magnitude error, when right"] = _pct(s["median_magnitude_error"][0])
    gap, n_gap = s.get("oracle_gap_closed", (None, 0))
    med = s.get("oracle_gap_closed_median", (None, 0))[0]
    out["oracle's held-out gap closed (sum / median)"] = "—" if not n_gap else f"{_pct(gap)} / {_pct(med)} (n={n_gap})"
    for key, label in (
        ("backlash_named_at_0.8", "backlash named at ≥ 0.8"),
        ("backlash_confident_wrong_name", "backlash named at ≥ 0.5"),
        ("backlash_located_unexplained", "backlash reported unexplained at its joint"),
    ):
        out[label] = _frac(*s[key]) if key in s else "—"
    out["effects stated at ≥ 0.8 that are true"] = _frac(*s["calibration"]["confident"])
    out["seconds per diagnosis, median / worst"] = f"{s['seconds_median']:.0f} / {s['seconds_worst']:.0f}"
    return out


BARS = {
    "clean twins called `no_mismatch`": "≥ 95 %",
    "crashes (twins without a row)": "0",
    "location, when the class is right": "≥ 95 %",
    "median magnitude error, when right": "≤ 20 %",
    "oracle's held-out gap closed (sum / median)": "≥ 90 %",
    "backlash named at ≥ 0.8": "≤ 10 %",
    "backlash reported unexplained at its joint": "located",
    "effects stated at ≥ 0.8 that are true": "≥ 90 %",
    "seconds per diagnosis, median / worst": "≤ 60",
    **{f"class right: {k}": "≥ 90 %" for k in CLASSES},
}


def generality() -> str:
    cols = [(m, sp) for sp in SPLITS for m in MODELS if column(m, sp) is not None]
    table = {c: cells(*c) for c in cols}
    head = ["", *[f"{m} ({sp})" for m, sp in cols], "bar"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label in next(iter(table.values())):
        if all(table[c].get(label, "—") == "—" for c in cols):  # a class no model here draws
            continue
        lines.append("| " + " | ".join([label, *[table[c].get(label, "—") for c in cols], BARS.get(label, "")]) + " |")
    return "\n".join(lines)


def calibration() -> str:
    groups = {sp: [r for m in MODELS if (c := column(m, sp)) for r in c[1]] for sp in SPLITS}
    for name in ("walker", "biped"):
        path = RESULTS / f"{name}_classes.jsonl"
        if path.exists():
            groups.setdefault("walker and biped (per-class rows)", []).extend(B.load(path))
    groups = {k: v for k, v in groups.items() if v}
    scores = {k: scoring.score(v)["calibration"] for k, v in groups.items()}
    head = ["stated confidence"] + [x for k in groups for x in (f"{k}, {len(groups[k])} twins: named", "true")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    nbins = len(next(iter(scores.values()))["bins"])
    for i in range(nbins):
        lo, hi = next(iter(scores.values()))["bins"][i]["confidence"]
        row = [f"{lo:.1f}–{hi:.1f}"]
        for k in groups:
            b = scores[k]["bins"][i]
            row += [str(b["named"]), str(b["true"]) if b["named"] else "—"]
        lines.append("| " + " | ".join(row) + " |")
    row = ["**≥ 0.8: share true**"]
    for k in groups:
        share, n = scores[k]["confident"]
        row += [f"**{_pct(share)} ({n})**" if n else "—", ""]
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"replace the tables between the markers in {DOC}")
    args = ap.parse_args(argv)
    text = f"{BEGIN}\n{generality()}\n\n**Confidence calibration**\n\n{calibration()}\n{END}"
    if not args.write:
        print(text)
        return 0
    doc = DOC.read_text()
    if BEGIN not in doc or END not in doc:
        ap.error(f"{DOC} has no {BEGIN} ... {END} markers")
    DOC.write_text(re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda _m: text, doc, flags=re.S))
    return 0


if __name__ == "__main__":
    sys.exit(main())
