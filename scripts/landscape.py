"""How far a dogbo level's 5-D landscape is from the reference's published one.

Simulates ``--n`` points of the reference's own 5-D grid (5 s, unperturbed) on ``--level`` and
prints the comparison (dogbo.sim.reference): share with DoG > 10, walking share by sixths of
T_step and k_placement, Cohen's κ, AUROC and Spearman, as a Markdown table, and as JSON with
``--out``.

    python scripts/landscape.py --n 2000 --level hardware --out docs/results/landscape_hardware.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dogbo.sim import reference
from dogbo.sim.robot import LEVELS


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="reference grid points simulated (at most 20,000)")
    ap.add_argument("--level", default="hardware", choices=LEVELS)
    ap.add_argument("--seed", type=int, default=0, help="which points: numpy default_rng(seed).choice")
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the numbers")
    args = ap.parse_args(argv)
    result = reference.compare_landscape(args.level, args.n, seed=args.seed, nthread=args.nthread)
    print(reference.format_table(result))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        tmp.replace(args.out)


if __name__ == "__main__":
    main()
