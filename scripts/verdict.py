"""Write the README's Results section from a run's claims.csv and metrics.csv (harness/report/verdict.py).

    python scripts/verdict.py [REPORT_DIR] [--readme README.md] [--print]

REPORT_DIR defaults to reports/published. Replaces what lies between ``<!-- verdict:begin -->`` and
``<!-- verdict:end -->`` in the README (the verdict prose, the run line and the claims table, all from
the CSVs); ``--print`` prints the section instead. (This replaces scripts/claims_table.py.)
"""
import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from harness.report.verdict import update_readme, verdict_from_dir
    from prt.errors import InputError

    p = argparse.ArgumentParser(prog="scripts/verdict.py", description=__doc__.split("\n")[0])
    p.add_argument("report_dir", nargs="?", default="reports/published")
    p.add_argument("--readme", default="README.md")
    p.add_argument("--print", action="store_true", help="print the section, change no file")
    a = p.parse_args(argv)
    try:
        if not os.path.exists(os.path.join(a.report_dir, "claims.csv")):
            raise InputError(f"{a.report_dir}: no claims.csv (run prt-harness reproduce-paper --out {a.report_dir})")
        if a.print:
            print(verdict_from_dir(a.report_dir))
            return 0
        changed = update_readme(a.readme, a.report_dir)
    except InputError as exc:
        print(f"scripts/verdict.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"{a.readme}: verdict from {a.report_dir} {'written' if changed else 'unchanged'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
