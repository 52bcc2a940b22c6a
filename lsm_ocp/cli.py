"""The `lsm-ocp` command: thin wrappers over the public API."""

from __future__ import annotations

import argparse
import json
import sys

from . import library
from .analysis import analyze
from .errors import LsmOcpError

SYSTEM_HELP = "a built-in name (see `lsm-ocp systems`) or path/to/file.py:function"


def _cmd_systems(args):
    for name, text in library.describe().items():
        print(f"{name:<20} {text}")
    return 0


def _cmd_check(args):
    report = analyze(library.load(args.system))
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report)
    return 0


def _parser():
    parser = argparse.ArgumentParser(
        prog="lsm-ocp",
        description="Nonlinear normal modes (Eigenmanifolds) of conservative mechanical systems.",
    )
    commands = parser.add_subparsers(dest="command", required=True)

    systems = commands.add_parser("systems", help="list the built-in systems")
    systems.set_defaults(run=_cmd_systems)

    check = commands.add_parser("check", help="theorem conditions at the equilibrium")
    check.add_argument("system", help=SYSTEM_HELP)
    check.add_argument("--json", action="store_true", help="print JSON instead of a table")
    check.set_defaults(run=_cmd_check)
    return parser


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.run(args)
    except (LsmOcpError, ValueError, OSError) as exc:
        print(f"lsm-ocp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
