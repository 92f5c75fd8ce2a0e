"""Seconds of one ``dogbo diagnose`` of 3 recordings x 8 s at 500 Hz (+ 1 held-out), on 2 threads.

    python scripts/bench_diagnose.py [--subject walker|hopper|cheetah|acrobot|finger|biped] [--seconds 8]
        [--budget-s 60] [--no-compare]

Prints the seconds of each stage and the total (goal: <= 60 s on 2 cores), measured in one run,
with the window test (the default) and without it, side by side (``--no-compare``: the default
only). ``--budget-s``: the diagnosis' budget; what the search skipped is printed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from dogbo.diagnose import benchmark as B
from dogbo.diagnose import diagnose, twins, write_recording
from dogbo.diagnose.residual import matched_model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", choices=(*B.SUBJECTS, "biped"), action="append")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--budget-s", type=float, help="the diagnosis' budget in seconds (default: none)")
    ap.add_argument("--no-compare", action="store_true", help="only the default (window test on)")
    args = ap.parse_args(argv)
    if args.budget_s is not None and not args.budget_s > 0:
        ap.error(f"--budget-s must be a positive number of seconds; got {args.budget_s:g}")
    for name in args.subject or ("walker", "biped"):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            subject = B.biped_subject(tmp) if name == "biped" else B.suite_subject(name)
            subject.duration_s = args.seconds
            nominal = mujoco.MjModel.from_xml_path(str(subject.xml))
            m, _, _ = matched_model(nominal, B.REC_DT)
            joint = next(m.joint(j).name for j in twins.hinge_joints(m))
            hidden = twins.Hidden(
                "frictionloss",
                joint,
                float(m.dof_frictionloss[m.joint(joint).dofadr[0]]),
                float(m.dof_frictionloss[m.joint(joint).dofadr[0]])
                + 0.01 * twins.joint_torque_scale(m, m.joint(joint).id),
            )
            twin = twins.build_twin(str(subject.xml), nominal, hidden, float(m.opt.timestep))
            rng = np.random.default_rng(0)
            files = []
            for i in range(4):
                rec = twins.record(
                    twin,
                    subject.controller(nominal, i),
                    *subject.start(nominal, i),
                    args.seconds,
                    B.REC_DT,
                    rng,
                    name=f"rec{i}",
                    stop=subject.stop,
                )
                files.append(write_recording(tmp / f"rec{i}.parquet", rec))
            for window_test in (True,) if args.no_compare else (True, False):  # side by side
                marks = []
                t0 = time.perf_counter()
                dg = diagnose(
                    subject.xml,
                    files[:3],
                    tmp / f"out{int(window_test)}",
                    heldout=files[3:],
                    nthread=2,
                    progress=lambda msg, t0=t0, marks=marks: marks.append((time.perf_counter() - t0, msg)),
                    window_test=window_test,
                    budget_s=args.budget_s,
                )
                total = time.perf_counter() - t0
                print(
                    f"{name}: {len(files) - 1} x {args.seconds:g} s at 500 Hz (+1 held out), hidden {hidden.kind} "
                    f"{hidden.target}, window test {'on' if window_test else 'off'}: verdict {dg['verdict']}, "
                    f"named {[(e['kind'], e['target']) for e in dg['effects']]}"
                )
                prev = 0.0
                for t, msg in marks:
                    if not msg.startswith("screen"):
                        print(f"  {t - prev:6.1f} s  -> {msg}")
                        prev = t
                print(f"  total {total:.1f} s (goal <= 60 s)")
                bud = dg["budget"]
                if bud["budget_s"] is not None:
                    skipped = "; ".join(bud["skipped"]) or "nothing"
                    print(f"  budget {bud['budget_s']:g} s (reserve {bud['reserve_s']:.1f} s), skipped: {skipped}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
