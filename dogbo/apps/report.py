"""``dogbo-report SWEEP_DIR [--out DIR]``: aggregate a sweep's result tables into figures and a table."""

from __future__ import annotations

import argparse

from dogbo.results import report


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="dogbo-report", description=__doc__)
    ap.add_argument("sweep_dir", help="directory searched recursively for result tables (*.parquet)")
    ap.add_argument("--out", default=None, help="where report.png and report.md go (default: SWEEP_DIR)")
    args = ap.parse_args(argv)
    fig, md = report.report(args.sweep_dir, args.out)
    print(md.read_text())
    print(f"wrote {fig} and {md}")


if __name__ == "__main__":
    main()
