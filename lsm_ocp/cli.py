"""The `lsm-ocp` command: thin wrappers over the public API."""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from . import library
from .analysis import analyze
from .collocation import Mesh
from .errors import LsmOcpError
from .mode import DEFAULT_MESH, solve_mode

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


def _mesh(args):
    return Mesh(
        intervals=args.intervals or DEFAULT_MESH.intervals,
        degree=args.degree or DEFAULT_MESH.degree,
        scheme=args.scheme or DEFAULT_MESH.scheme,
    )


def _cmd_mode(args):
    system = library.load(args.system)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mode = solve_mode(system, args.mode, args.energy, args.rosenberg, _mesh(args))
    if args.json:
        data = mode.to_dict()
        data.pop("segments"), data.pop("unknowns")
        data["warnings"] = [str(w.message) for w in caught]
        print(json.dumps(data, indent=2))
    else:
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        print(mode.summary())
    return 0 if mode.verified and not mode.problems else 1


def _add_mesh_options(parser):
    parser.add_argument("--intervals", type=int, help="collocation intervals per half period")
    parser.add_argument("--degree", type=int, help="collocation polynomial degree")
    parser.add_argument("--scheme", choices=["legendre", "radau"], help="collocation points")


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

    mode = commands.add_parser("mode", help="one brake trajectory, verified independently")
    mode.add_argument("system", help=SYSTEM_HELP)
    mode.add_argument("--mode", type=int, default=1, help="linear mode number (1 = lowest)")
    mode.add_argument("--energy", type=float, default=1.0, help="J above the equilibrium")
    mode.add_argument("--rosenberg", action="store_true", help="quarter-period symmetric problem")
    _add_mesh_options(mode)
    mode.add_argument("--json", action="store_true", help="print JSON instead of a summary")
    mode.set_defaults(run=_cmd_mode)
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
