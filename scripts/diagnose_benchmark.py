"""Blind benchmark of ``dogbo diagnose``: twins with hidden effects, diagnosed and scored.

    python scripts/diagnose_benchmark.py --subject walker --twins 60 --out docs/results/diagnosis
    python scripts/diagnose_benchmark.py --subject biped --twins 60 --out docs/results/diagnosis
    python scripts/diagnose_benchmark.py --subject hopper --twins 24 --first-seed 5000 --classes ... --budget-s 60
    python scripts/diagnose_benchmark.py --score docs/results/diagnosis   # tables and figures only
    # per-class supplement: classes cycled by seed, into OUT/<subject>_classes.jsonl
    python scripts/diagnose_benchmark.py --subject biped --twins 48 --first-seed 5000 \
        --classes frictionloss,damping,armature,mass,actuator_gain,ground_stiffness,ground_damping,ground_friction

Results are appended per twin to ``OUT/<subject>.jsonl`` (a killed run resumes); ``--score``
writes ``OUT/score.json``, the confusion matrices and the detection-limit curves.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from dogbo.diagnose import benchmark as B
from dogbo.diagnose import scoring


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", choices=(*B.SUBJECTS, "biped"), action="append")
    ap.add_argument("--twins", type=int, default=60)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--out", default="docs/results/diagnosis")
    ap.add_argument("--score", metavar="DIR", help="only score existing results in DIR")
    ap.add_argument(
        "--clean-only",
        action="store_true",
        help="draw clean twins only (false-alarm rate), into OUT/<subject>_clean.jsonl",
    )
    ap.add_argument("--nthread", type=int, default=2, help="threads of the batched one-step replays")
    ap.add_argument(
        "--refit",
        choices=("one_step", "multistep"),
        default="one_step",
        help="the diagnosis' final fit of the named terms (default one_step)",
    )
    ap.add_argument(
        "--no-window-test",
        dest="window_test",
        action="store_false",
        help="skip the diagnosis' window test of front runners below the one-step bar",
    )
    ap.add_argument("--budget-s", type=float, help="seconds per diagnosis (the search stops gracefully)")
    ap.add_argument(
        "--classes",
        help="comma-separated hidden-effect classes, cycled by seed (a per-class "
        "supplement), into OUT/<subject>_classes.jsonl",
    )
    args = ap.parse_args(argv)
    if args.budget_s is not None and not args.budget_s > 0:
        ap.error(f"--budget-s must be a positive number of seconds; got {args.budget_s:g}")
    classes = tuple(args.classes.split(",")) if args.classes else None
    if classes:
        unknown = [k for k in classes if k not in B.twins.CLASSES]
        if unknown:
            ap.error(f"unknown classes {unknown}; choose from {', '.join(B.twins.CLASSES)}")
        if args.clean_only:
            ap.error("--classes and --clean-only exclude each other")
    out = Path(args.score or args.out)
    if not args.score:
        for name in args.subject or ("walker", "biped"):
            subject = B.biped_subject(out / "models") if name == "biped" else B.suite_subject(name)
            t0 = time.perf_counter()
            suffix = "_clean" if args.clean_only else "_classes" if classes else ""
            B.run(
                subject,
                args.twins,
                out / f"{name}{suffix}.jsonl",
                first_seed=args.first_seed,
                progress=lambda msg: print(msg, flush=True),
                classes=("clean",) if args.clean_only else classes or B.twins.CLASSES,
                stratified=bool(classes),
                nthread=args.nthread,
                refit=args.refit,
                window_test=args.window_test,
                budget_s=args.budget_s,
            )
            print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    scores = {}
    for path in sorted(out.glob("*.jsonl")):
        rows = B.load(path)
        scores[path.stem] = scoring.score(rows)
        if "_clean" not in path.stem:  # clean-only files: a false-alarm rate, nothing to picture
            scoring.benchmark_figures(rows, out, path.stem)
    # each subject's blind benchmark pooled with its per-class supplement (same draws, classes cycled)
    for main_file in sorted(out.glob("*_classes.jsonl")):
        subject = main_file.stem[: -len("_classes")]
        if (out / f"{subject}.jsonl").exists():
            rows = B.load(out / f"{subject}.jsonl") + B.load(main_file)
            scores[f"{subject}_pooled"] = scoring.score(rows)
            scoring.benchmark_figures(rows, out, f"{subject}_pooled")
    # the models the diagnosis was not developed on, pooled: their calibration table and backlash
    newer = [p for p in sorted(out.glob("*_classes.jsonl")) if p.stem[: -len("_classes")] not in ("walker", "biped")]
    if newer:
        rows = [r for p in newer for r in B.load(p)]
        scores["new_models_pooled"] = scoring.score(rows) | {"files": [p.name for p in newer]}
    (out / "score.json").write_text(json.dumps(scores, indent=1))
    print(json.dumps(scores, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
