"""``dogbo``: the command-line entry with subcommands (``dogbo diagnose …``).

The Hydra apps (``dogbo-map``, ``dogbo-run``, …) keep their own entry points; ``diagnose`` takes
plain file arguments, as a tool scripted by others.
"""

from __future__ import annotations

import argparse
import sys
import time

from dogbo.diagnose import diagnose
from dogbo.diagnose.recordings import RecordingError


def _diagnose(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    try:
        dg = diagnose(
            args.model,
            args.recordings,
            args.out,
            heldout=args.heldout,
            noise_qpos=args.noise_qpos,
            noise_qvel=args.noise_qvel,
            nthread=args.threads,
            report=not args.no_report,
            progress=say,
            extra_terms=args.extra_terms or (),
            refit=args.refit,
            window_test=args.window_test,
            budget_s=args.budget_s,
        )
    except (RecordingError, ValueError, FileNotFoundError, FileExistsError, ImportError) as err:
        print(f"dogbo diagnose: error: {err}", file=sys.stderr)
        return 2
    names = (
        ", ".join(f"{e.get('physics', e['kind'])} {e['target']} = {e['value']:.4g} {e['unit']}" for e in dg["effects"])
        or "none"
    )
    one = dg["fit"]["heldout_one_step_nrmse"]
    print(
        f"verdict: {dg['verdict']}; effects: {names}; held-out one-step NRMSE {one['before']:.3f} -> "
        f"{one['after']:.3f}; written to {args.out}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dogbo", description="dogbo command-line tools")
    sub = ap.add_subparsers(dest="command", required=True)
    d = sub.add_parser(
        "diagnose",
        help="locate and name the physics a MuJoCo model misses against recordings",
        description="Locate where a MuJoCo model and real recordings differ, name the missing "
        "physics in MuJoCo's terms, fit it, and show the held-out fit improve.",
    )
    d.add_argument("--model", required=True, help="MJCF of the simulator")
    d.add_argument(
        "--recordings",
        required=True,
        nargs="+",
        metavar="FILE",
        help="CSV/Parquet recordings, one trajectory per file (time, qpos_*, qvel_*, ctrl_*)",
    )
    d.add_argument(
        "--heldout",
        nargs="+",
        metavar="FILE",
        help="held-out recordings (default: the last third of --recordings, by trajectory)",
    )
    d.add_argument("--noise-qpos", type=float, metavar="SIGMA", help="sensor noise of qpos (rad or m)")
    d.add_argument("--noise-qvel", type=float, metavar="SIGMA", help="sensor noise of qvel (rad/s or m/s)")
    d.add_argument("--out", required=True, metavar="DIR", help="output directory (diagnosis.json, report.md, …)")
    d.add_argument("--threads", type=int, default=2, help="MuJoCo rollout threads (default 2)")
    d.add_argument(
        "--extra-terms",
        nargs="+",
        choices=["contact_offset"],
        metavar="KIND",
        help="opt-in candidates beyond the default library: contact_offset (a geom meeting the "
        "ground earlier or later than modelled; reported as kind 'other')",
    )
    d.add_argument(
        "--refit",
        choices=["one_step", "multistep"],
        default="one_step",
        help="final fit of the named terms: one_step (default) or multistep (jointly on 0.02 s "
        "open-loop windows with mujoco.sysid; needs mujoco[sysid])",
    )
    d.add_argument(
        "--no-window-test",
        dest="window_test",
        action="store_false",
        help="accept terms on one-step evidence alone (skip the window test of the front "
        "runners below the one-step bar)",
    )
    d.add_argument(
        "--budget-s",
        type=float,
        metavar="SECONDS",
        help="stop the search gracefully after about this many seconds; the report says what was skipped",
    )
    d.add_argument("--no-report", action="store_true", help="skip the pictures and report.md")
    d.add_argument("--quiet", action="store_true", help="no progress messages")
    d.set_defaults(func=_diagnose)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
