"""``prt-harness``: the command line. Each subcommand lives in its own module ``harness/cli/<name>.py``
exposing ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.

Bad input (:class:`prt.errors.InputError`) prints one line on stderr and exits with 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand modules, in the order --help lists them
COMMANDS = [
    "harness.cli.bench",
    "harness.cli.render",
    "harness.cli.reference",
    "harness.cli.compare",
    "harness.cli.reproduce",
    "harness.cli.sweep",
    "harness.cli.viewer",
]


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr (``prog: error: message``), exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="prt-harness",
                                description="All-frequency wavelet PRT with adaptive mesh subdivision, "
                                            "validated against Mitsuba 3.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = importlib.import_module(name)
        sp = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def main(argv=None) -> int:
    from prt.errors import InputError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"prt-harness {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"prt-harness {args.command}: interrupted (caches written so far are kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
