"""Re-run the benchmark rows a rule change can reach, and merge them.

A change to the budget rule reaches the rows at a budget's edge (``--select edge``, the default);
a change to the verdict of searches whose terms all ended refuted or weak reaches the rows that
ended there, ``unexplained`` at the worst DoF or ``no_mismatch`` within the floor's margin
(``--select refuted_terms``); a change to the window test reaches the rows whose search
ran one (``--select window_tests``); a change to the survivors of the held-out need reaches the
rows with two or more terms, one of them weak (``--select held_drops``).

    # the rows whose search hit the budget or took over 45 s, in two shards (one per core)
    python scripts/diagnose_rerun.py docs/results/diagnosis{,/dev?,/untouched}/*_classes.jsonl \\
        --shard 0/2 --scratch /tmp/rerun &
    python scripts/diagnose_rerun.py ... --shard 1/2 --scratch /tmp/rerun &
    # then: replace those rows in place (atomically) and print old against new
    python scripts/diagnose_rerun.py docs/results/diagnosis{,/dev?,/untouched}/*_classes.jsonl \\
        --scratch /tmp/rerun --merge

A change to how the benchmark measures the oracle reaches only the ``fit.heldout_one_step_nrmse.oracle``
of the rows whose hidden effect changes the contacts (a ground term): ``--oracle`` recomputes it
in place (atomically) at the row's own noise levels, with no diagnosis run. Only ``*_classes``
files: their corrected models were measured over their own floors (ground terms recalibrate it);
the per-draw files (``walker.jsonl``, ``biped.jsonl``) predate that and measured both over the
nominal floor, and the biped's rows were drawn on an earlier biped model: they are left as they are.

    python scripts/diagnose_rerun.py docs/results/diagnosis{,/dev?,/untouched}/*_classes.jsonl --oracle

A row is re-drawn from its seed with its file's class cycle (``*_classes``: the widened
benchmark's cycle of its model, stratified) and diagnosed with ``--budget-s``; the re-drawn hidden
effect must equal the row's, or the script stops. Re-runs are appended per row to the scratch
folder (a killed run resumes). Every other row is the same computation and is not re-run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import mujoco

from dogbo.diagnose import benchmark as B

#: the class cycle each model's ``*_classes.jsonl`` was drawn with (stratified by seed)
CYCLES = {"acrobot": B.NO_GROUND_CYCLE, "walker": B.GROUND_CYCLE[:8], "biped": B.GROUND_CYCLE[:8]}


def at_edge(row: dict, over_s: float) -> bool:
    """Whether ``row``'s search hit its budget or took more than ``over_s`` seconds."""
    return bool((row.get("budget") or {}).get("hit")) or float(row["seconds"]) > over_s


def refuted_terms(row: dict, over_s: float = 0.0) -> bool:
    """Whether ``row``'s verdict came from terms over the bar that all ended refuted or weak:
    ``unexplained`` at the worst DoF, or ``no_mismatch`` within the floor's margin."""
    if row["effects"] or not row.get("weak_terms"):
        return False
    cells = row.get("unexplained") or []
    return row["verdict"] == "no_mismatch" or (bool(cells) and bool(cells[0].get("terms")))


def window_tested(row: dict, over_s: float = 0.0) -> bool:
    """Whether ``row``'s search ran a window test of front runners (``Windows.test``)."""
    return any(step.get("window_tests") for step in row.get("trace") or [])


def held_drops(row: dict, over_s: float = 0.0) -> bool:
    """Whether the held-out need can have dropped one of ``row``'s terms and kept another (the
    survivors' refit): two or more terms ended named or weak, one of them weak."""
    weak = row.get("weak_terms") or []
    return bool(weak) and len(weak) + len(row["effects"]) >= 2


SELECT = {"edge": at_edge, "refuted_terms": refuted_terms, "window_tests": window_tested, "held_drops": held_drops}


def _scratch(scratch: Path, path: Path) -> Path:
    rel = Path(os.path.relpath(path.resolve(), Path.cwd())).as_posix().replace("/", "__").replace("..", "up")
    return scratch / rel


def _names(row: dict) -> str:
    return ", ".join(f"{e['kind']}:{e['target']} {e['confidence']:.2f}" for e in row["effects"]) or "-"


def _same_hidden(a: dict, b: dict) -> bool:
    if a["kind"] != b["kind"] or a.get("target") != b.get("target"):
        return False
    va, vb = a.get("value"), b.get("value")
    return va == vb or (isinstance(va, float) and isinstance(vb, float) and math.isclose(va, vb, rel_tol=1e-9))


def rerun(
    paths: list[Path],
    scratch: Path,
    over_s: float,
    budget_s: float,
    nthread: int,
    shard: tuple[int, int],
    seeds: set[int] | None = None,
    select: str = "edge",
):
    pick = SELECT[select]
    todo = [(p, r) for p in paths for r in B.load(p) if pick(r, over_s) and (seeds is None or r["seed"] in seeds)]
    k, n = shard
    todo = todo[k::n]
    print(f"{len(todo)} rows to re-run (shard {k}/{n})", flush=True)
    subjects: dict[str, B.Subject] = {}
    for path, row in todo:
        name = row["subject"]
        if name not in subjects:
            subjects[name] = B.biped_subject(scratch / "models") if name == "biped" else B.suite_subject(name)
        out = _scratch(scratch, path)
        out.parent.mkdir(parents=True, exist_ok=True)
        [new] = B.run(
            subjects[name],
            1,
            out,
            first_seed=row["seed"],
            nthread=nthread,
            classes=CYCLES.get(name, B.GROUND_CYCLE),
            stratified=True,
            budget_s=budget_s,
        )
        if not _same_hidden(new["hidden"], row["hidden"]):
            raise SystemExit(
                f"{path} seed {row['seed']}: re-drawn hidden effect {new['hidden']} differs from the row's "
                f"{row['hidden']} (wrong class cycle for {name}?)"
            )
        print(f"{path} {row['seed']}: {row['seconds']:.1f} s -> {new['seconds']:.1f} s; {_names(new)}", flush=True)


def _draw(path: Path) -> tuple[tuple[str, ...], bool]:
    """The classes a results file was drawn with and whether cycled by seed (stratified)."""
    name = path.stem
    if name.endswith("_classes"):
        return CYCLES.get(name[: -len("_classes")], B.GROUND_CYCLE), True
    return B.twins.CLASSES, False


def reoracle(paths: list[Path], nthread: int) -> None:
    """Recompute the held-out oracle NRMSE of every ground-effect row, in place (atomically)."""
    from dogbo.diagnose.fit import REFLOOR
    from dogbo.diagnose.pipeline import oracle_nrmse

    subjects: dict[str, tuple] = {}
    for path in paths:
        if not path.stem.endswith("_classes"):
            print(f"{path}: not a *_classes file, left as it is", flush=True)
            continue
        rows = B.load(path)
        todo = [r for r in rows if r["hidden"]["kind"] in REFLOOR and r["subject"] != "biped"]
        if not todo:
            continue
        classes, stratified = _draw(path)
        for row in todo:
            name = row["subject"]
            if name not in subjects:
                sub = B.suite_subject(name)
                nominal = mujoco.MjModel.from_xml_path(str(sub.xml))
                subjects[name] = (sub, nominal, B.pilot(sub, nominal))
            sub, nominal, scales = subjects[name]
            twin, recs = B.make_twin(sub, nominal, row["seed"], scales, classes, stratified)
            if not _same_hidden(twin.hidden.as_dict(), row["hidden"]):
                raise SystemExit(
                    f"{path} seed {row['seed']}: re-drawn hidden effect {twin.hidden} differs from the row's"
                )
            fit = row["fit"]["heldout_one_step_nrmse"]
            old = fit["oracle"]
            fit["oracle"] = oracle_nrmse(
                sub.xml,
                recs[:3],
                recs[3:],
                [twin.hidden.as_dict()],
                row["noise"]["qpos"],
                row["noise"]["qvel"],
                nthread,
            )
            print(f"{path} {row['seed']} {row['hidden']['kind']}: oracle {old:.5f} -> {fit['oracle']:.5f}", flush=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".jsonl")
        with os.fdopen(fd, "w") as fh:
            for r in rows:
                fh.write(json.dumps(r, default=float) + "\n")
        os.replace(tmp, path)


def merge(paths: list[Path], scratch: Path) -> None:
    for path in paths:
        src = _scratch(scratch, path)
        if not src.exists():
            continue
        new = {r["seed"]: r for r in B.load(src)}
        old = B.load(path)
        for r in old:
            if r["seed"] in new:
                n = new[r["seed"]]
                print(
                    f"{path.parent.name or '.'}/{path.name} {r['seed']} {r['hidden']['kind']}: "
                    f"{r['seconds']:.1f} -> {n['seconds']:.1f} s | {r['verdict']}: {_names(r)} -> "
                    f"{n['verdict']}: {_names(n)}"
                )
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".jsonl")
        with os.fdopen(fd, "w") as fh:
            for r in old:
                fh.write(json.dumps(new.get(r["seed"], r), default=float) + "\n")
        os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path, help="benchmark results (JSONL)")
    ap.add_argument("--scratch", type=Path, help="folder of the re-run rows (required but with --oracle)")
    ap.add_argument("--oracle", action="store_true", help="recompute the ground rows' oracle NRMSE in place")
    ap.add_argument("--over-s", type=float, default=45.0, help="re-run rows that took longer than this")
    ap.add_argument("--budget-s", type=float, default=60.0)
    ap.add_argument("--nthread", type=int, default=1)
    ap.add_argument("--shard", default="0/1", help="k/n: re-run every n-th row from the k-th")
    ap.add_argument("--select", choices=tuple(SELECT), default="edge", help="which rows to re-run (default edge)")
    ap.add_argument("--seed", type=int, action="append", help="only these seeds (of the rows selected)")
    ap.add_argument("--merge", action="store_true", help="replace the rows with their re-runs")
    args = ap.parse_args(argv)
    missing = [str(p) for p in args.files if not p.exists()]
    if missing:
        ap.error(f"no such results: {', '.join(missing)}")
    try:
        k, n = (int(x) for x in args.shard.split("/"))
        assert 0 <= k < n
    except (ValueError, AssertionError):
        ap.error(f"--shard must be k/n with 0 <= k < n; got {args.shard!r}")
    if args.oracle:
        reoracle(args.files, args.nthread)
        return 0
    if args.scratch is None:
        ap.error("--scratch is required (but with --oracle)")
    if args.merge:
        merge(args.files, args.scratch)
    else:
        seeds = set(args.seed) if args.seed else None
        rerun(args.files, args.scratch, args.over_s, args.budget_s, args.nthread, (k, n), seeds, args.select)
    return 0


if __name__ == "__main__":
    sys.exit(main())
