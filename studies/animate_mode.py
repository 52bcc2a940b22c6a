"""An animated GIF of a built-in mechanism swinging along one nonlinear normal mode.

Left: the mechanism (pendulums as chains of 1 m links, the coupled masses as two blocks
on rails); right: the mode's path in the (q1, q2) plane over the family's generator. The
family is traced from the linear limit up to the requested energy (cached in out/families/)
and its top mode is animated over one period by `lsm_ocp.animate.animate_mode` (what
`lsm-ocp animate FAMILY --energy E` does too). Writes SYSTEM-mode-M-E.gif.

    python studies/animate_mode.py SYSTEM --mode M --energy E [--quick] [--out DIR]
"""

from __future__ import annotations

import sys
from dataclasses import replace

from _common import Study, study_parser
from lsm_ocp.animate import animate_mode
from PIL import Image

import lsm_ocp

FRAMES = {False: 60, True: 8}  # quick -> frames per period
DPI = {False: 100, True: 50}


def parse(argv):
    parser = study_parser(__doc__)
    parser.add_argument("system", help="a built-in system, e.g. double-pendulum-s1")
    parser.add_argument("--mode", type=int, default=1, help="linear mode number (1 = lowest)")
    parser.add_argument("--energy", type=float, default=5.0, help="J above the equilibrium")
    parser.add_argument(
        "--max-step",
        type=float,
        help="largest energy step of the trace, J (default min(E/100, 1), E/10 with --quick)",
    )
    parser.add_argument("--fps", type=int, default=20)
    return parser.parse_args(argv)


def animate(study: Study, args) -> None:
    system = lsm_ocp.library.get(args.system)
    max_step = args.max_step or min(args.energy / (10 if study.quick else 100), 1.0)
    family = study.family(system, args.mode, args.energy, max_step)
    top = family.modes[-1] if len(family) else None
    reached = top is not None and abs(top.energy - args.energy) <= 1e-9 * args.energy
    if not study.check(reached and top.verified, f"a verified mode at {args.energy:g} J"):
        return
    family.model(system)  # the cached family is of this model (FileError otherwise) ...
    top = replace(top, system=system)  # ... drawn with its kinematics (older caches lack them)
    frames = FRAMES[study.quick]
    path = study.out / f"{system.name}-mode{args.mode}-E{args.energy:g}.gif"
    animate_mode(top, path, family=family, frames=frames, fps=args.fps, dpi=DPI[study.quick])
    with Image.open(path) as gif:
        study.check(gif.n_frames == frames, f"{path.name}: {gif.n_frames} frames, one period")
    print(f"  wrote {path}")


def main(argv=None) -> int:
    args = parse(argv)
    study = Study(args)
    animate(study, args)
    return study.finish()


if __name__ == "__main__":
    sys.exit(main())
