"""The `lsm-ocp` command: thin wrappers over the public API.

Only the standard library is imported before `main` has set up the signals, so that a
Ctrl-C (or SIGTERM) at any moment, start-up included, ends the command with exit code
130 (143) and one line, not a traceback. Long traces stop at their next step and keep
every mode (see `lsm_ocp.interrupts`); a signal that arrives once the work of `family`,
`branches` or `sweep` is complete is said at the end, with the same exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import sys
import warnings
from pathlib import Path

SYSTEM_HELP = (
    "a built-in name (see `lsm-ocp systems`), path/to/file.py:function, or path/to/robot.urdf "
    "(with --stiffness)"
)
_URDF_FLAGS = ("stiffness", "rest_angle", "joints", "lock", "gravity")


def _numbers(text: str, what: str, single: bool = False):
    """A float, or a list of floats for a comma list (not if `single`); ValueError naming
    `what`."""
    parts = [part.strip() for part in str(text).split(",")]
    expected = "a number" if single else "a number or a comma list of numbers (e.g. 10 or 10,20)"
    try:
        values = [float(part) for part in parts]
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not {expected}.") from None
    if single and len(values) > 1:
        raise ValueError(f"{what}: {text!r} is not {expected} (it takes one value).")
    bad = [part for part, value in zip(parts, values, strict=True) if not math.isfinite(value)]
    if bad:
        raise ValueError(f"{what}: {text!r} has values that are not finite ({', '.join(bad)}).")
    return values[0] if len(values) == 1 else values


def _assignments(items, flag: str, example: str) -> dict:
    """NAME=VALUE texts (repeated `flag`) as name -> the text after '='."""
    out = {}
    for item in items or []:
        name, equals, value = str(item).partition("=")
        name = name.strip()
        if not equals or not name or not value.strip():
            raise ValueError(f"{flag} {item!r} is not NAME=VALUE (e.g. {flag} {example}).")
        if name in out:
            raise ValueError(f"{flag} {name} is given more than once.")
        out[name] = value
    return out


def _system(args):
    """The MechanicalSystem of the SYSTEM argument (or --system): a built-in, a file's
    function or a URDF (with --stiffness, --rest-angle, --joints, --lock, --gravity),
    then the --param values applied with `with_params`."""
    spec = args.system
    if spec.lower().endswith(".urdf"):
        system = _urdf_system(args)
    else:
        given = _given_flags(args, _URDF_FLAGS)
        if given:
            raise ValueError(
                f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} only to a "
                f"URDF SYSTEM (path/to/robot.urdf); set the parameters of {spec} with --param "
                "NAME=VALUE (e.g. --param stiffness=12)."
            )
        from .model import library

        system = library.load(spec)
    return _with_param_values(system, getattr(args, "param", None))


def _urdf_system(args):
    """`from_urdf` of the URDF SYSTEM with the URDF options of `args`; its suggestions
    of what to do in the form of flags, the URDF parser's complaints on one line (each
    one with --verbose)."""
    from .model.urdf import URDFError, URDFParserWarning, from_urdf

    if args.stiffness is None:
        raise ValueError(
            f"{args.system} is a URDF: --stiffness is required (one value for every joint, or "
            "a comma list with one per joint, in N m / rad or N / m), since a robot without "
            "springs has in general no strict minimum of V."
        )
    joints = None
    if args.joints is not None:
        joints = [name.strip() for name in args.joints.split(",")]
        if not all(joints):
            raise ValueError(f"--joints {args.joints!r} has an empty joint name.")
    locked = {
        name: _numbers(value, f"--lock {name}", single=True)
        for name, value in _assignments(args.lock, "--lock", "elbow=0.5").items()
    }
    gravity = 9.81 if args.gravity is None else _numbers(args.gravity, "--gravity", True)
    rest = args.rest_angle
    if rest is not None and rest.strip().lower() != "mid":
        rest = _numbers(rest, "--rest-angle")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", URDFParserWarning)
        try:
            system = from_urdf(
                args.system,
                stiffness=_numbers(args.stiffness, "--stiffness"),
                joints=joints,
                rest_angle=rest,
                gravity=gravity,
                locked=locked,
            )
        except URDFError as exc:
            raise URDFError(exc.cli) from None  # the suggestion as flags
    for w in caught:
        if not isinstance(w.message, URDFParserWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        elif getattr(args, "verbose", False):
            print("\n".join(f"urdf: {text}" for text in w.message.messages), file=sys.stderr)
        else:
            print(f"warning: {w.message} (--verbose lists them)", file=sys.stderr)
    return system


def _with_param_values(system, items):
    """`system` with the --param NAME=VALUE `items` applied (each checked on its own)."""
    values = {}
    for name, text in _assignments(items, "--param", "stiffness=12").items():
        if name not in system.param_names:
            raise ValueError(
                f"--param {name}: {system.name} has no parameter {name!r}; its parameters are "
                f"{', '.join(system.param_names) or 'none'}."
            )
        values[name] = _numbers(text, f"--param {name}")
        try:
            system.with_params(**{name: values[name]})
        except ValueError as exc:
            raise ValueError(f"--param {name}={text}: {exc}") from None
    return system.with_params(**values) if values else system


def _given_system(args):
    """The system of an optional --system (None without), or ValueError for SYSTEM
    options given without it."""
    if args.system is not None:
        return _system(args)
    given = _given_flags(args, (*_URDF_FLAGS, "param"))
    if given:
        raise ValueError(f"{', '.join(given)} set(s) the model of --system; give --system too.")
    return None


def _given_flags(args, flags) -> list[str]:
    """The options among `flags` (argparse dests) given on the command line, as --names."""
    return [
        "--" + flag.replace("_", "-")
        for flag in flags
        if getattr(args, flag, None) not in (None, [])
    ]


def _check_outputs(*outputs) -> None:
    """Before any work: each output (flag, path or None, kind) can be written, kind
    "file", "folder", "any" (a file or a folder: an atlas) or "figure" (a file of a
    format matplotlib writes); FileError or ValueError naming the flag otherwise."""
    from .io.files import check_output

    for flag, path, kind in outputs:
        if path is None or path == "":
            continue
        if kind == "figure":
            _check_figure_format(flag, Path(path))
        check_output(path, flag, "file" if kind == "figure" else kind)


def _spec_output_paths(args, outputs) -> tuple:
    """((name, path) of the file, (name, path) of the figure) of a spec's command: the
    flag's path where given (named by the flag), else the spec's [output] one (named by
    the spec and its key), the path None where neither gives one."""
    spec = f"{args.spec} [output]"
    out = ("--out", Path(args.out)) if args.out else (f"{spec} file", outputs["file"])
    figure = ("--plot", Path(args.plot)) if args.plot else (f"{spec} figure", outputs["figure"])
    return out, figure


def _check_figure_format(flag, path) -> None:
    """ValueError unless matplotlib writes figures of `path`'s suffix."""
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix.lstrip(".").lower() not in formats:
        raise ValueError(
            f"{flag} {path}: a figure is written as .png or .pdf (or {', '.join(sorted(formats))}),"
            f" not {path.suffix or 'a file without a suffix'!r}."
        )


def _figure_path(path) -> Path:
    """`path` (of a figure checked by `_check_outputs`) with its folders created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _cmd_systems(args):
    from .model import library

    for name, text in library.describe().items():
        print(f"{name:<20} {text}")
    return 0


def _cmd_check(args):
    from .model.analysis import analyze
    from .model.limits import equilibrium_limit_problems

    system = _system(args)
    report = analyze(system)
    outside = equilibrium_limit_problems(system, report.equilibrium, cli=True)
    if args.json:
        print(json.dumps({**report.to_dict(), "joint_limit_problems": outside}, indent=2))
    else:
        print(report)
        for text in outside:
            print(f"  joint limits: {text}")
    return 0


def _mesh(args):
    """The Mesh of --intervals/--degree/--scheme, or None (the default mesh, refined where
    verification needs) when none is given."""
    from .numerics.collocation import Mesh
    from .orbit.problem import DEFAULT_MESH

    if not (args.intervals or args.degree or args.scheme):
        return None
    return Mesh(
        intervals=args.intervals or DEFAULT_MESH.intervals,
        degree=args.degree or DEFAULT_MESH.degree,
        scheme=args.scheme or DEFAULT_MESH.scheme,
    )


def _cmd_mode(args):
    from .io.files import check_writable
    from .solve import solve_mode

    _check_outputs(("--save", args.save, "file"), ("--out", args.out, "file"))
    system = _system(args)
    samples = _trajectory_samples(args)
    if args.save:
        check_writable(args.save, args.force)  # before the work, not after
    mode = solve_mode(
        system,
        args.mode,
        args.energy,
        args.rosenberg,
        _mesh(args),
        method=args.method,
        progress=True,  # on stderr: --json concerns stdout
    )
    if args.save:
        mode.save(args.save, overwrite=args.force)
    if args.out:
        from .io.export import write_trajectory

        write_trajectory(mode, args.out, samples, overwrite=args.force)
    if args.json:
        data = mode.to_dict()
        data.pop("unknowns")
        data["warnings"] = list(args.warned)
        if args.out:
            data["trajectory"] = {"file": args.out, "samples": samples}
        print(json.dumps(data, indent=2))
    else:
        print(mode.summary())
        if args.out:
            print(f"  wrote {args.out} ({samples} samples over one period)")
    if not mode.on_family:
        print(
            f"lsm-ocp mode: the orbit is NOT established as a member of family {args.mode}",
            file=sys.stderr,
        )
    return 0 if mode.verified and not mode.problems and mode.on_family else 1


def _trajectory_samples(args) -> int:
    """--samples (default 1001), after checking that --out may be written (before the
    work, not after)."""
    from .io.export import check_trajectory_writable

    if args.out is None:
        if args.samples is not None:
            raise ValueError("--samples sets the rows of the --out trajectory; give --out too.")
        return 0
    samples = 1001 if args.samples is None else args.samples
    if samples < 2:
        raise ValueError(f"--samples {samples}: a period needs at least 2 samples (both ends).")
    check_trajectory_writable(args.out, args.force)
    return samples


def _family_json(family) -> dict:
    return {
        "system": family.system_info,
        "mode": family.mode,
        "rosenberg": family.rosenberg,
        "modes": len(family),
        "energies": family.energies.tolist(),
        "periods": family.periods.tolist(),
        "brake_points": family.brake_points.tolist(),
        "closures": family.closures.tolist(),
        "potential_gaps": family.potential_gaps.tolist(),
        "all_verified": family.all_verified,
        "folds": family.folds,
        "branch_points": family.branch_points,
        "equilibrium_crossings": family.equilibrium_crossings,
        "stop_reason": family.stop_reason,
        "stop_kind": family.stop.kind.name,
        "timings": family.timings,
    }


def _cmd_family(args):
    from . import interrupts
    from .io.files import locked

    _check_resume_flags(args)
    _check_outputs(("--out", args.out, "file"), ("--plot", args.plot, "figure"))
    with locked(args.out):  # a second writer is refused before any work
        system = _system(args)
        with interrupts.deferred():  # a signal after the last step: said at the end
            return _trace_family(args, system)


def _cmd_vary(args):
    """`lsm-ocp vary`: outputs checked first, then `trace_parameter`, the file, the
    figure and the summary; exit 0 when the value was reached with every mode verified."""
    from . import interrupts
    from .io.files import check_writable, locked

    _check_resume_flags(args)
    _check_outputs(("--out", args.out, "file"), ("--plot", args.plot, "figure"))
    if not args.resume:  # a resume continues the file
        check_writable(Path(args.out), args.force)
    varied = [p for p in args.param or [] if "=" not in p]
    if len(varied) != 1:
        raise ValueError(
            "give the parameter to vary as --param NAME (one, e.g. --param stiffness or "
            "--param 'stiffness[2]'); --param NAME=VALUE sets the nominal system's values."
        )
    args.param = [p for p in args.param if "=" in p]
    with locked(args.out):  # a second writer is refused before any work
        system = _system(args)
        with interrupts.deferred():
            return _vary(args, system, varied[0])


def _vary(args, system, parameter: str) -> int:
    from . import interrupts
    from .continuation.parameter_family import ParameterStopKind
    from .vary import trace_parameter

    family = trace_parameter(
        system,
        args.mode,
        args.energy,
        parameter,
        args.to,
        max_step=args.max_step,
        checkpoint=args.out,  # rewritten after every orbit, and at the end
        resume=args.out if args.resume else None,
        overwrite=args.force,
    )
    if family.stop.kind is ParameterStopKind.INTERRUPTED:
        print(
            f"lsm-ocp vary: {family.stop.message}: {len(family)} modes in {args.out}",
            file=sys.stderr,
        )
        return interrupts.exit_code(interrupts.received())
    if args.plot:
        from .viz.plot import parameter_figure

        parameter_figure(family, _figure_path(args.plot))
    print(family.summary())
    print(f"  saved {args.out}" + (f", figure {args.plot}" if args.plot else ""))
    complete = f"the file is complete ({len(family)} modes in {args.out})"
    reached = family.stop.kind is ParameterStopKind.REACHED and family.all_verified
    return _interrupted_after("vary", "the continuation", complete) or (0 if reached else 1)


def _cmd_curve(args):
    """`lsm-ocp curve`: outputs checked first, then `trace_special_point` on the stored
    family, the file, the figure and the summary; exit 0 when the value was reached with
    every point verified, settled and confirmed."""
    from . import interrupts
    from .curves import trace_special_point
    from .io.files import check_writable, locked

    _check_outputs(("--out", args.out, "file"), ("--plot", args.plot, "figure"))
    check_writable(Path(args.out), args.force)
    family = _loaded_family(args.family, None)
    with locked(args.out), interrupts.deferred():
        curve = trace_special_point(
            family,
            args.point,
            args.param,
            args.to,
            max_step=args.max_step,
            checkpoint=args.out,  # rewritten after every point, and at the end
            overwrite=args.force,
        )
        return _curve_done(args, curve)


def _curve_done(args, curve) -> int:
    from . import interrupts
    from .continuation.parameter_family import ParameterStopKind

    if curve.stop.kind is ParameterStopKind.INTERRUPTED:
        message = f"lsm-ocp curve: {curve.stop.message}: {len(curve)} points in {args.out}"
        print(message, file=sys.stderr)
        return interrupts.exit_code(interrupts.received())
    if args.plot:
        from .viz.curves import plot_special_curves

        plot_special_curves(curve, _figure_path(args.plot))
    print(curve.summary())
    print(f"  saved {args.out}" + (f", figure {args.plot}" if args.plot else ""))
    complete = f"the file is complete ({len(curve)} points in {args.out})"
    held = curve.all_verified and curve.all_confirmed
    reached = curve.stop.kind is ParameterStopKind.REACHED and held
    return _interrupted_after("curve", "the curve", complete) or (0 if reached else 1)


def _check_resume_flags(args) -> None:
    """ValueError for --resume with --force (family, vary, sweep: the same rule)."""
    if args.resume and args.force:
        raise ValueError(
            "--resume and --force exclude each other: --resume keeps the file and continues "
            "it, --force replaces it with a new run; give one of them."
        )


def _trace_family(args, system):
    from . import interrupts
    from .continuation.family import StopKind
    from .continuation.trace import trace_family

    out = Path(args.out)
    mesh = _mesh(args)
    family = trace_family(
        system,
        args.mode,
        args.energy_max,
        rosenberg=args.rosenberg,
        mesh=mesh,
        max_step=args.max_step,
        checkpoint=out,
        resume=out if args.resume else None,
        progress=True,  # on stderr: --json concerns stdout
        overwrite=args.force,
    )
    if family.stop.kind is StopKind.INTERRUPTED:
        print(
            f"lsm-ocp family: {family.stop_reason}: {len(family)} modes in {out}", file=sys.stderr
        )
        return interrupts.exit_code(interrupts.received())
    if not len(family):
        if args.json:
            print(json.dumps(_family_json(family), indent=2))
        code = _no_family(system, family, out)
    else:
        code = _family_outputs(args, system, family, out)
    complete = f"the file is complete ({len(family)} modes in {out})"
    return _interrupted_after("family", "the family", complete) or code


def _interrupted_after(command: str, work: str, complete: str) -> int | None:
    """After `work` that ended on its own (not stopped by a signal): None if no stop was
    asked for meanwhile (the signal arriving in the last phase: finishing, saving,
    figures), else the signal's exit code, having said that the output is `complete`."""
    from . import interrupts

    if not interrupts.requested():
        return None
    print(f"lsm-ocp {command}: interrupted after {work} was complete; {complete}", file=sys.stderr)
    return interrupts.exit_code(interrupts.received())


def _family_outputs(args, system, family, out) -> int:
    """The joint-limit lines, figure and summary (or JSON) of a traced `family`; the exit
    code (1 unless every mode is verified)."""
    _print_limit_problems(system, family.equilibrium)
    if args.plot:
        from .viz.plot import family_figure

        family_figure(family, _figure_path(args.plot))
    if args.json:
        print(json.dumps(_family_json(family), indent=2))
    else:
        print(family.summary())
        print(f"  saved {out}" + (f", figure {args.plot}" if args.plot else ""))
    return 0 if family.all_verified and len(family) else 1


def _no_family(system, family, out) -> int:
    """Say why a family has no mode (the joint limits first, where the equilibrium
    leaves them), write no figure; exit code 1."""
    from .continuation.family import StopKind

    printed = _print_limit_problems(system, family.equilibrium)
    reason = family.stop_reason.rstrip(".")
    if printed and family.stop.kind is StopKind.JOINT_LIMITS:
        reason = "the equilibrium leaves the joint limits (above)"  # said in flag form
    print(
        f"lsm-ocp family: no mode of family {family.mode}: {reason}; no figure written (the "
        f"header is in {out})",
        file=sys.stderr,
    )
    return 1


def _print_limit_problems(system, equilibrium) -> bool:
    """The equilibrium's problems against the joint limits, on stderr (nothing if none);
    whether there were any."""
    from .model.limits import equilibrium_limit_problems

    problems = equilibrium_limit_problems(system, equilibrium, cli=True)
    for text in problems:
        print(f"lsm-ocp family: joint limits: {text}", file=sys.stderr)
    return bool(problems)


def _loaded_family(path, system=None):
    """The family in `path` (of its stored model; a `system` given must be that model),
    with at least one mode."""
    from .continuation.family import load_family
    from .errors import FileError

    family = load_family(path, system)
    if not len(family):
        raise FileError(f"{path} holds no modes yet (header only): nothing to show.")
    return family


def _cmd_export(args):
    from .io.export import write_trajectory

    _check_outputs(("--out", args.out, "file"))
    samples = _trajectory_samples(args)
    family = _loaded_family(args.file, None)
    mode = family.mode_at(args.energy)
    write_trajectory(mode, args.out, samples, overwrite=args.force)
    return _reported(mode, f"{args.out} ({samples} samples over one period)")


def _cmd_verify(args):
    from .orbit.brake import BrakeKind
    from .orbit.verify import verify_orbit, verify_segments

    family = _loaded_family(args.file, _given_system(args))
    system = family.model()
    print(
        f"{system.name} family {family.mode}: re-verifying {len(family)} modes "
        f"with {args.method} (rtol = atol = {args.tol:g}; the segment test where the "
        "full-period closure fails)"
    )
    print(
        f"{'E (J)':>12} {'T (s)':>12} {'closure':>9} {'drift':>9} {'rests':>5} {'gap (J)':>10}  ok"
    )
    failures = 0
    for mode in family.modes:
        check = verify_orbit(
            system,
            mode.q0,
            mode.period,
            mode.equilibrium,
            mode.params,
            args.tol,
            args.tol,
            args.method,
        )
        decided = ""
        if not check.passed and mode.kind != BrakeKind.THROUGH_EQUILIBRIUM:
            check = verify_segments(
                system,
                mode.collocation_sample,
                mode.period,
                mode.equilibrium,
                energy=mode.energy,
                params=mode.params,
                kind=mode.kind,
                closure=check,
                method=args.method,
                rtol=args.tol,
                atol=args.tol,
            )
            defect = float("nan") if check.polished_defect is None else check.polished_defect
            decided = f" (by {check.segments} segments, polished defect {defect:.1e})"
        failures += not check.passed
        print(
            f"{mode.energy:>12.6g} {mode.period:>12.8g} {check.closure_error:>9.1e} "
            f"{check.energy_drift:>9.1e} {check.rest_points:>5d} {check.potential_gap:>10.2e}"
            f"  {'yes' if check.passed else 'NO'}{decided}"
        )
    print(f"{len(family) - failures} of {len(family)} modes verified")
    return 0 if failures == 0 else 1


def _cmd_animate(args):
    from .viz.animate import animate_mode, check_animation_path

    _check_outputs(("--out", args.out, "file"))
    out = check_animation_path(args.out, args.force)  # before the work, not after
    mode, family = _animated_mode(args)
    animate_mode(mode, out, family=family, frames=args.frames, fps=args.fps, plane=args.plane)
    return _reported(mode, f"{out} ({args.frames} frames over one period)")


def _reported(mode, written: str) -> int:
    """Print a mode's period, verdict and problems and what was written; the exit code
    (1 if the mode is not verified or has problems)."""
    print(
        f"{mode.system.name} mode {mode.mode} at E = {mode.energy:.8g} J: period "
        f"T = {mode.period:.12g} s, verified: {'yes' if mode.verified else 'NO'}"
    )
    for text in mode.problems:
        print(f"  problem: {text}")
    print(f"  wrote {written}")
    return 0 if mode.verified and not mode.problems else 1


def _animated_mode(args):
    """(mode, family or None) of `animate`'s source: a mode file, a family file's mode
    at --energy, or SYSTEM's mode --mode at --energy (default 1 J), solved."""
    kind = _file_kind(args.system)
    if kind is None:
        from . import solve_mode  # through the package's table: wherever it lives

        system = _system(args)
        energy = 1.0 if args.energy is None else args.energy
        return solve_mode(system, args.mode, energy), None
    given = _given_flags(args, (*_URDF_FLAGS, "param"))
    if given:
        raise ValueError(
            f"{', '.join(given)} set(s) the model of a SYSTEM; {args.system} carries its model."
        )
    if kind == "mode":
        from . import Mode

        if args.energy is not None:
            raise ValueError(f"--energy: {args.system} holds one mode; leave --energy out.")
        return Mode.load(args.system), None
    if kind == "family":
        if args.energy is None:
            raise ValueError(f"{args.system} is a family file: give --energy (J).")
        family = _loaded_family(args.system)
        return family.mode_at(args.energy), family
    from .errors import FileError

    raise FileError(
        f"{args.system} holds a {kind!r}; animate takes a mode file (mode --save), a family "
        "file or a SYSTEM."
    )


def _file_kind(spec):
    """The kind of the lsm_ocp file `spec` ("mode", "family", ...), or None when `spec`
    is not a file but a SYSTEM (a built-in name, file.py:function, robot.urdf)."""
    from .errors import FileError

    path = Path(spec)
    if path.suffix.lower() in (".json", ".jsonl") and not path.is_file():
        raise FileError(f"{path}: no such file (a mode or family file was expected).")
    if spec.lower().endswith((".urdf", ".py")) or not path.is_file():
        return None

    with open(path, encoding="utf-8", errors="replace") as stream:
        first = stream.readline()
    try:
        identity = json.loads(first)
    except json.JSONDecodeError:
        identity = None
    if not isinstance(identity, dict) or identity.get("format") != "lsm_ocp":
        raise FileError(f"{path} is not an lsm_ocp file (nor a URDF, nor a file.py:function).")
    return identity.get("kind")


@contextlib.contextmanager
def _one_line_warnings():
    """Within the block (a command's run), each warning is printed once on stderr as one
    line "warning: ..." (not Python's "file:line: UserWarning" and source line; a text
    warned twice, e.g. by a solve and the trace inside it, once); yields the list of the
    texts printed."""
    printed = []

    def show(message, category, filename, lineno, file=None, line=None):
        if str(message) not in printed:
            printed.append(str(message))
            print(f"warning: {message}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield printed


def _cmd_plot(args):
    from .viz.plot import family_figure

    _check_outputs(("--out", args.out, "figure"))
    if len(args.files) == 1 and Path(args.files[0]).is_dir():  # a tree of `lsm-ocp branches`
        from .continuation.branches import load_branches
        from .viz.plot import plot_bifurcations

        plot_bifurcations(load_branches(args.files[0]), _figure_path(args.out))
        print(f"wrote {args.out} (bifurcation diagram)")
        return 0
    families = [_loaded_family(path, None) for path in args.files]
    n = min(f.equilibrium.size for f in families)
    for flag, value in (("--i", args.i), ("--j", args.j)):
        if not 1 <= value <= n:
            raise ValueError(f"{flag} {value} is not a coordinate: the families have 1 .. {n}.")
    family_figure(families, _figure_path(args.out), coordinates=(args.i - 1, args.j - 1))
    print(f"wrote {args.out}")
    return 0


def _cmd_branches(args):
    import os

    from . import interrupts
    from .continuation.branches import trace_branches, tree_interrupted

    path = Path(args.file)
    family = _loaded_family(path, None)
    _reachable(family, args.energy_max, args.max_step)
    folder = Path(args.out) if args.out else path.with_name(f"{path.stem}-branches")
    _check_outputs(("--out", folder, "folder"), ("--plot", args.plot, "figure"))
    with interrupts.deferred():  # a signal after the last branch: said at the end
        root = trace_branches(
            family,
            depth=args.depth,
            energy_max=args.energy_max,
            max_step=args.max_step,
            progress=True,  # on stderr: --json concerns stdout
            folder=folder,
            root_file=os.path.relpath(path.resolve(), folder.resolve().parent),
        )
        code = _branches_outputs(args, root, folder)
    if tree_interrupted(root):
        print("lsm-ocp branches: interrupted; resume with the same command", file=sys.stderr)
        return interrupts.exit_code(interrupts.received())
    complete = f"the folder is complete ({folder})"
    return _interrupted_after("branches", "the tree", complete) or code


def _branches_outputs(args, root, folder) -> int:
    """The figure and summary (or JSON) of a traced tree, and on stderr why it has no
    branch where its root has nothing to switch onto; the exit code (1 unless it has
    branches and all are verified)."""
    from .continuation.branches import nothing_to_switch, tree_members

    members = tree_members(root)[1:]
    reason = nothing_to_switch(root, args.energy_max or root.energy_max)
    if reason:
        print(f"lsm-ocp branches: {reason}", file=sys.stderr)
    if args.plot:
        from .viz.plot import plot_bifurcations

        plot_bifurcations(root, _figure_path(args.plot))
    if args.json:
        rows = [
            {
                "label": member.parent_info.get("label"),
                "name": member.name,
                "origin": member.origin.to_dict(),
                "modes": len(member),
                "energies": [float(member.energies.min()), float(member.energies.max())]
                if len(member)
                else None,
                "all_verified": member.all_verified,
                "stop": member.stop.to_dict(),
            }
            for member in members
        ]
        print(json.dumps(rows, indent=2))
    else:
        print(f"{root.name}: {len(members)} branches in {folder} (index.json)")
        for point, reason in (item for member in [root, *members] for item in member.unswitched):
            print(f"  {point.kind.value} at {point.energy:.6g} J: {reason}")
        if args.plot:
            print(f"  figure {args.plot}")
    return 0 if members and all(m.all_verified and len(m) for m in members) else 1


def _reachable(family, energy_max, max_step) -> None:
    """Before the work: the branches of `family` to `energy_max` in steps of `max_step`
    (J; default the family's) are within `continuation.options.MAX_STEPS` (else the
    ValueError of `ContinuationOptions.resolved`)."""
    from dataclasses import replace

    options = replace(family.options, max_step=max_step or family.max_step)
    options.resolved(energy_max or family.energy_max)


def _cmd_design(args):
    from .io.files import check_writable
    from .redesign.design import design, designed_families, read_design_spec
    from .viz.plot import design_figure

    arguments, outputs = read_design_spec(args.spec)
    arguments["allow"] = tuple(dict.fromkeys([*arguments.get("allow", ()), *args.allow]))
    (out_name, out), (figure_name, figure) = _spec_output_paths(args, outputs)
    _check_outputs((out_name, out, "file"), (figure_name, figure, "figure"))
    if out:
        check_writable(out, args.force)  # before the work, not after
    result = design(**arguments)
    if args.json:
        data = result.to_dict()
        ends = [homotopy["end"] for homotopy in data["homotopies"]]
        for mode in data["modes"] + data["design_modes"] + ends:
            if mode is not None:
                mode.pop("unknowns")
        print(json.dumps(data, indent=2))
    else:
        print(result.summary())
    if out:
        result.save(out, overwrite=args.force)
    if figure:
        design_figure(result, designed_families(result), _figure_path(figure))
    if not args.json:
        print(f"  wrote {', '.join(str(path) for path in (out, figure) if path)}")
    return 0 if result.verified else 1


def _cmd_sweep(args):
    from . import interrupts
    from .scale.atlas import read_sweep_spec, sweep

    _check_resume_flags(args)
    arguments, outputs = read_sweep_spec(args.spec)
    (out_name, out), (figure_name, figure) = _spec_output_paths(args, outputs)
    _check_outputs((out_name, out, "any"), (figure_name, figure, "figure"))
    with interrupts.deferred():  # a signal after the last cell: said at the end
        atlas = sweep(
            **arguments,
            client=args.scheduler,
            workers=args.workers,
            out=out,
            resume=args.resume,
            overwrite=args.force,
        )
        if atlas.interrupted:
            _print_interrupted_sweep(atlas, out)
            return interrupts.exit_code(interrupts.received())
        print(atlas.summary())
        if figure:
            from .viz.plot import atlas_figure

            atlas_figure(atlas, _figure_path(figure))
        print(f"  wrote {out}" + (f", figure {figure}" if figure else ""))
        code = 0 if not atlas.failures else 1
    return _interrupted_after("sweep", "the sweep", f"the file is complete ({out})") or code


def _print_interrupted_sweep(atlas, out) -> None:
    """The line of an interrupted sweep: what is in `out`, and how to go on."""
    status = atlas.dataset["status"].values
    done = int((status != "").sum())
    if done:
        text = f"{done} of {status.size} families in {out} (continue with --resume)"
    else:  # no atlas and no journal written: nothing to resume
        text = f"no family finished, nothing written to {out} (run it again, without --resume)"
    print(f"lsm-ocp sweep: interrupted: {text}", file=sys.stderr)


def _cmd_atlas(args):
    from .scale.atlas import load_atlas

    _check_outputs(("--plot", args.plot, "figure"))
    atlas = load_atlas(args.file)
    select = {
        name: _numbers(value, f"--select {name}", single=True)
        for name, value in _assignments(args.select, "--select", "rest_angle=0").items()
    }
    print(atlas.summary())
    if args.plot:
        from .viz.plot import atlas_figure

        quantities = [q.strip() for q in args.quantities.split(",")] if args.quantities else None
        atlas_figure(
            atlas, _figure_path(args.plot), energy=args.energy, select=select, quantities=quantities
        )
        print(f"  wrote {args.plot}")
    return 0


def _positive_float(text: str) -> float:
    """argparse type: a positive, finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive, finite number")
    return value


def _positive_int(text: str) -> int:
    """argparse type: a positive integer."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive integer")
    return value


def _bounded_count(module: str, constant: str, unit: str):
    """argparse type: a positive integer at most the bound `constant` of `module` (read
    when the flag is given, so that building the parser imports nothing)."""

    def parse(text: str) -> int:
        value = _positive_int(text)
        most = getattr(importlib.import_module(module, __package__), constant)
        if value > most:
            raise argparse.ArgumentTypeError(
                f"{value} {unit} are more than the {most} served ({constant}: the memory and "
                "time of more would be out of reach); give at most that"
            )
        return value

    return parse


def _cmd_regulate(args):
    """The plant (the model, --plant-param changes, --damping) regulated onto the mode of
    a family file at --energy, of a mode file, or of SYSTEM --mode at --energy."""
    from . import regulate

    _check_regulation_request(args)
    system, target, (damping, limit) = _regulation_target(args)
    changes = _assignments(args.plant_param, "--plant-param", "stiffness=10.5")
    plant = None
    if changes:
        plant = system.with_params(
            **{k: _numbers(v, f"--plant-param {k}") for k, v in changes.items()}
        )
    result = regulate(
        system,
        target,
        damping,
        controller=args.controller,
        reference=args.reference,
        plant=plant,
        periods=args.periods,
        torque_limit=limit,
        samples_per_period=args.samples_per_period,
        progress=True,  # on stderr
    )
    print(result.summary())
    if args.out:
        result.export(args.out, overwrite=args.force)
        print(f"  wrote {args.out} ({result.t.size} samples)")
    if args.save:
        result.save(args.save, overwrite=args.force)
        print(f"  saved {args.save}")
    if args.plot:
        from .viz.plot import plot_regulation

        plot_regulation(result, _figure_path(args.plot))
        print(f"  figure {args.plot}")
    return 0


def _regulation_target(args):
    """(model, target mode, (damping, torque limit)) of `regulate`'s source: a family
    file's mode at --energy, a mode file's, or SYSTEM's mode --mode at --energy (default
    1 J). --damping and --torque-limit are checked against the model before the target is
    found (a solve, for SYSTEM), and named in their refusals."""
    from . import Mode, solve_mode
    from .control.regulation import check_damping, check_torque_limit

    kind = _file_kind(args.system)
    if kind is None:
        system, source = _system(args), None
    elif kind == "family":
        if args.energy is None:
            raise ValueError(f"{args.system} is a family file: give --energy (J).")
        source = _loaded_family(args.system)
        system = source.model()
    elif kind == "mode":
        source = Mode.load(args.system)
        system = source.system
    else:
        raise ValueError(f"{args.system} holds a {kind!r}: give a family or mode file or a SYSTEM.")
    damping = check_damping(_numbers(args.damping, "--damping"), system.n, "--damping")
    limit = None
    if args.torque_limit is not None:
        limit = _numbers(args.torque_limit, "--torque-limit")
        limit = check_torque_limit(limit, system.n, "--torque-limit")
    if source is None:
        target = solve_mode(system, args.mode, 1.0 if args.energy is None else args.energy)
    else:
        target = source if kind == "mode" else source.mode_at(args.energy)
    return system, target, (damping, limit)


def _check_regulation_request(args) -> None:
    """Before the work: the outputs of `regulate` can be written (--save, --out not
    replaced without --force), and the run's samples are within `checks.MAX_SAMPLES`."""
    from .checks import MAX_SAMPLES
    from .io.export import check_trajectory_writable
    from .io.files import check_writable

    _check_outputs(
        ("--out", args.out, "file"), ("--save", args.save, "file"), ("--plot", args.plot, "figure")
    )
    if args.out:
        check_trajectory_writable(args.out, args.force)
    if args.save:
        check_writable(args.save, args.force)
    samples = args.periods * args.samples_per_period + 1
    if samples > MAX_SAMPLES:
        raise ValueError(
            f"--periods {args.periods} x --samples-per-period {args.samples_per_period} is "
            f"{samples} samples, more than the {MAX_SAMPLES} a run holds; lower either."
        )


def _add_regulate(commands):
    regulate = commands.add_parser(
        "regulate", help="simulate the damped robot regulated onto a mode, and its torque"
    )
    _add_system_options(
        regulate, help="a family file (with --energy), a mode file, or a SYSTEM: " + SYSTEM_HELP
    )
    regulate.add_argument("--mode", type=_positive_int, default=1, help="linear mode of SYSTEM")
    regulate.add_argument(
        "--energy", type=_positive_float, help="J above the equilibrium (SYSTEM: default 1)"
    )
    regulate.add_argument(
        "--damping", required=True, metavar="D[,D...]", help="joint damping, N m s/rad (or N s/m)"
    )
    regulate.add_argument("--controller", choices=["orbit", "tracking"], default="orbit")
    regulate.add_argument("--reference", choices=["natural", "harmonic"], default="natural")
    regulate.add_argument(
        "--plant-param",
        action="append",
        metavar="NAME=VALUE",
        help="a parameter of the simulated robot that differs from the model (repeatable)",
    )
    regulate.add_argument(
        "--periods",
        type=_bounded_count(".control.regulation", "MAX_PERIODS", "periods"),
        default=20,
        help="simulated periods (at most 1000)",
    )
    regulate.add_argument(
        "--samples-per-period", type=_positive_int, default=200, help="output samples per period"
    )
    regulate.add_argument("--torque-limit", metavar="U[,U...]", help="saturation, N m (or N)")
    regulate.add_argument("--out", help="the run: .csv (t, q_*, qdot_*, p_*, energy, u_*) or .npz")
    regulate.add_argument("--save", help="the Regulation with its model (JSON)")
    regulate.add_argument("--plot", help="also write the figure (PNG or PDF)")
    regulate.add_argument("--force", action="store_true", help="replace --out / --save files")
    regulate.set_defaults(run=_cmd_regulate)


def _tolerance(text: str) -> float:
    """argparse type: an integrator tolerance double precision can follow."""
    value = _positive_float(text)
    if not 1e-14 <= value <= 1e-3:
        raise argparse.ArgumentTypeError(
            f"{text!r} must lie in [1e-14, 1e-3] (below 1e-14 double precision cannot follow)"
        )
    return value


def _add_mesh_options(parser):
    parser.add_argument(
        "--intervals",
        type=_bounded_count(".numerics.collocation", "MAX_MESH_INTERVALS", "intervals"),
        help="collocation intervals per half period",
    )
    parser.add_argument(
        "--degree", type=_positive_int, help="collocation polynomial degree (1 .. 9)"
    )
    parser.add_argument("--scheme", choices=["legendre", "radau"], help="collocation points")


def _add_force(parser, what):
    parser.add_argument(
        "--force", action="store_true", help=f"replace {what} even if it holds modes"
    )


def _add_system_options(parser, option=False, help=SYSTEM_HELP):
    """SYSTEM (an optional --system if `option`) and the options that build it: --param
    for any system, the URDF flags."""
    if option:
        parser.add_argument("--system", help=help)
    else:
        parser.add_argument("system", help=help)
    parser.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="set a parameter of the system (repeatable; a vector as a comma list)",
    )
    urdf = parser.add_argument_group("URDF systems (SYSTEM = path/to/robot.urdf)")
    urdf.add_argument(
        "--stiffness",
        metavar="K[,K...]",
        help="joint stiffness in N m/rad (N/m if prismatic): one value, or one per joint; required",
    )
    urdf.add_argument(
        "--rest-angle",
        metavar="R[,R...]",
        help="spring rest positions in rad or m, or mid: the midpoints of the joint limits "
        "(default 0)",
    )
    urdf.add_argument(
        "--joints", metavar="A,B,...", help="the joints that move (the others are held at 0)"
    )
    urdf.add_argument(
        "--lock",
        action="append",
        metavar="NAME=VALUE",
        help="hold a joint at VALUE (rad or m; repeatable)",
    )
    urdf.add_argument("--gravity", metavar="G", help="m/s^2 along -z (default 9.81)")
    urdf.add_argument(
        "--verbose", action="store_true", help="print each complaint of the URDF parser"
    )


def _add_trajectory_options(parser, required=False):
    parser.add_argument(
        "--out",
        required=required,
        help="write the orbit over one period: .csv (columns t, q_*, qdot_*, p_*, energy) or .npz",
    )
    parser.add_argument(
        "--samples",
        type=_bounded_count(".checks", "MAX_SAMPLES", "samples"),
        help="uniform samples over one period, both ends included (default 1001, at most 1000000)",
    )


def _parser():
    parser = argparse.ArgumentParser(
        prog="lsm-ocp",
        description="Nonlinear normal modes (Eigenmanifolds) of conservative mechanical systems.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    for add in (
        _add_systems,
        _add_check,
        _add_mode,
        _add_family,
        _add_vary,
        _add_curve,
        _add_export,
        _add_verify,
        _add_animate,
        _add_plot,
        _add_branches,
        _add_design,
        _add_sweep,
        _add_atlas,
        _add_regulate,
    ):
        add(commands)
    return parser


def _add_systems(commands):
    """The `systems` command."""
    systems = commands.add_parser("systems", help="list the built-in systems")
    systems.set_defaults(run=_cmd_systems)


def _add_check(commands):
    """The `check` command."""
    check = commands.add_parser("check", help="theorem conditions at the equilibrium")
    _add_system_options(check)
    check.add_argument("--json", action="store_true", help="print JSON instead of a table")
    check.set_defaults(run=_cmd_check)


def _add_mode(commands):
    """The `mode` command."""
    mode = commands.add_parser("mode", help="one brake trajectory, verified independently")
    _add_system_options(mode)
    mode.add_argument("--mode", type=_positive_int, default=1, help="linear mode (1 = lowest)")
    mode.add_argument("--energy", type=_positive_float, default=1.0, help="J above the equilibrium")
    mode.add_argument("--rosenberg", action="store_true", help="quarter-period symmetric problem")
    mode.add_argument(
        "--method",
        choices=["auto", "direct", "continuation"],
        default="auto",
        help="auto: by continuation from the linear limit (the family's member); direct: a "
        "cold solve",
    )
    _add_mesh_options(mode)
    mode.add_argument("--save", help="write the mode and its model (JSON)")
    _add_trajectory_options(mode)
    mode.add_argument(
        "--force",
        action="store_true",
        help="replace the --save file even if it holds modes, and an existing --out file",
    )
    mode.add_argument("--json", action="store_true", help="print JSON instead of a summary")
    mode.set_defaults(run=_cmd_mode)


def _add_family(commands):
    """The `family` command."""
    family = commands.add_parser("family", help="trace a family (Eigenmanifold) in energy")
    _add_system_options(family)
    family.add_argument("--mode", type=_positive_int, default=1, help="linear mode (1 = lowest)")
    family.add_argument(
        "--energy-max", type=_positive_float, default=10.0, help="J above the equilibrium"
    )
    family.add_argument("--rosenberg", action="store_true", help="quarter-period symmetric problem")
    family.add_argument("--max-step", type=_positive_float, help="largest energy step in J")
    family.add_argument("--out", required=True, help="family file (JSON), also the checkpoint")
    family.add_argument(
        "--resume", action="store_true", help="continue the run saved in --out (same options)"
    )
    _add_force(family, "--out")
    family.add_argument("--plot", help="also write a figure (PNG or PDF)")
    _add_mesh_options(family)
    family.add_argument("--json", action="store_true", help="print JSON instead of a summary")
    family.set_defaults(run=_cmd_family)


def _add_vary(commands):
    """The `vary` command."""
    vary = commands.add_parser(
        "vary", help="one mode at fixed energy followed as a parameter of the system varies"
    )
    _add_system_options(vary)  # --param NAME=VALUE sets the nominal system; --param NAME varies
    vary.add_argument("--mode", type=_positive_int, default=1, help="linear mode (1 = lowest)")
    vary.add_argument(
        "--energy", type=_positive_float, required=True, help="J above the equilibrium"
    )
    vary.add_argument("--to", type=float, required=True, help="the parameter value to reach")
    vary.add_argument("--max-step", type=_positive_float, help="largest step in the parameter")
    vary.add_argument(
        "--out", required=True, help="the parameter family file (JSON lines), also the checkpoint"
    )
    vary.add_argument(
        "--resume", action="store_true", help="continue the run saved in --out (same request)"
    )
    _add_force(vary, "--out")
    vary.add_argument("--plot", help="also write a figure (PNG or PDF)")
    vary.set_defaults(run=_cmd_vary)


def _add_curve(commands):
    """The `curve` command."""
    curve = commands.add_parser(
        "curve", help="a special point of a stored family followed as a parameter varies"
    )
    curve.add_argument("family", help="the energy family file (JSON lines) holding the point")
    curve.add_argument(
        "--point",
        type=_positive_int,
        required=True,
        help="the special point K of the family, counted from 1 as its summary lists them",
    )
    curve.add_argument("--param", required=True, help="the parameter: NAME or 'NAME[i]' (i from 1)")
    curve.add_argument("--to", type=float, required=True, help="the parameter value to reach")
    curve.add_argument("--max-step", type=_positive_float, help="largest step in the parameter")
    curve.add_argument("--out", required=True, help="the curve file (JSON lines)")
    _add_force(curve, "--out")
    curve.add_argument("--plot", help="also write a figure (PNG or PDF)")
    curve.set_defaults(run=_cmd_curve)


def _add_export(commands):
    """The `export` command."""
    export = commands.add_parser(
        "export", help="the trajectory of a stored family's mode at one energy (CSV or npz)"
    )
    export.add_argument("file", help="family file (JSON lines)")
    export.add_argument(
        "--energy", type=_positive_float, required=True, help="J above the equilibrium"
    )
    _add_trajectory_options(export, required=True)
    export.add_argument("--force", action="store_true", help="replace an existing --out file")
    export.set_defaults(run=_cmd_export)


def _add_verify(commands):
    """The `verify` command."""
    verify = commands.add_parser("verify", help="re-verify every mode of a family file")
    verify.add_argument("file")
    _add_system_options(
        verify, option=True, help=f"the model, checked against the one in the file: {SYSTEM_HELP}"
    )
    verify.add_argument("--method", choices=["dop853", "cvodes"], default="dop853")
    verify.add_argument(
        "--tol", type=_tolerance, default=1e-12, help="integrator rtol = atol (1e-14 .. 1e-3)"
    )
    verify.set_defaults(run=_cmd_verify)


def _add_animate(commands):
    """The `animate` command."""
    animate = commands.add_parser(
        "animate", help="a GIF (or MP4) of one period of a mode: the mechanism and its path"
    )
    _add_system_options(
        animate,
        help="a mode file (mode --save), a family file (with --energy), or a SYSTEM: "
        + SYSTEM_HELP,
    )
    animate.add_argument("--mode", type=_positive_int, default=1, help="linear mode of SYSTEM")
    animate.add_argument(
        "--energy",
        type=_positive_float,
        help="J above the equilibrium: of the family file's mode, or SYSTEM's (default 1)",
    )
    animate.add_argument("--out", required=True, help=".gif (or .mp4, with ffmpeg)")
    animate.add_argument(
        "--frames",
        type=_bounded_count(".viz.animate", "MAX_FRAMES", "frames"),
        default=60,
        help="frames per period (at most 1000)",
    )
    animate.add_argument("--fps", type=_positive_int, default=20, help="frames per second")
    animate.add_argument(
        "--plane",
        choices=["auto", "xz", "yz", "xy"],
        default="auto",
        help="the plane the mechanism is drawn on (z up; auto: the side view xz or yz in which "
        "it moves most)",
    )
    animate.add_argument("--force", action="store_true", help="replace an existing --out file")
    animate.set_defaults(run=_cmd_animate)


def _add_plot(commands):
    """The `plot` command."""
    plot = commands.add_parser(
        "plot", help="generator and backbone of family files, or a branches folder's diagram"
    )
    plot.add_argument("files", nargs="+")
    plot.add_argument("--out", required=True, help="PNG or PDF")
    plot.add_argument("--i", type=int, default=1, help="coordinate on the horizontal axis")
    plot.add_argument("--j", type=int, default=2, help="coordinate on the vertical axis")
    plot.set_defaults(run=_cmd_plot)


def _add_branches(commands):
    """The `branches` command."""
    branches = commands.add_parser(
        "branches", help="switch at a family file's branch points and trace the branches"
    )
    branches.add_argument("file", help="family file (JSON lines)")
    branches.add_argument("--depth", type=_positive_int, default=1, help="levels of the tree")
    branches.add_argument(
        "--energy-max", type=_positive_float, help="J above the equilibrium (default the file's)"
    )
    branches.add_argument("--max-step", type=_positive_float, help="J (default the file's)")
    branches.add_argument(
        "--out", help="folder of the branch files and index.json (default FILE-branches/)"
    )
    branches.add_argument("--plot", help="also write the bifurcation diagram (PNG or PDF)")
    branches.add_argument("--json", action="store_true", help="print JSON instead of a summary")
    branches.set_defaults(run=_cmd_branches)


def _add_design(commands):
    """The `design` command."""
    design = commands.add_parser("design", help="choose parameters of V so that modes meet targets")
    design.add_argument("spec", help="TOML: system, parameters, bounds, [[targets]], [output]")
    design.add_argument("--out", help="design file (JSON); default [output] file of the spec")
    design.add_argument("--plot", help="figure of the designed families; default [output] figure")
    _add_force(design, "the design file")
    design.add_argument("--json", action="store_true", help="print JSON instead of a table")
    design.add_argument(
        "--allow",
        action="append",
        default=[],
        metavar="KIND",
        help="accept this kind of crossing on the homotopy from the nominal parameters: "
        '"resonance", "branch point" or "fold" (a note then, not a problem; repeatable; '
        "added to the spec's allow). A crossing not allowed makes the design fail: exit 1",
    )
    design.set_defaults(run=_cmd_design)


def _add_sweep(commands):
    """The `sweep` command."""
    sweep = commands.add_parser(
        "sweep", help="an atlas: families over a grid of parameters, on a dask cluster"
    )
    sweep.add_argument("spec", help="TOML: system, energy_max, [grid], modes, energies, [output]")
    sweep.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="a running dask scheduler (tcp://host:8786); default a local cluster",
    )
    sweep.add_argument(
        "--workers", type=_positive_int, help="local worker processes (default one per core)"
    )
    sweep.add_argument("--out", help="atlas file (.nc or .zarr); default [output] file of the spec")
    sweep.add_argument("--plot", help="also write the atlas figure (PNG or PDF)")
    sweep.add_argument(
        "--resume", action="store_true", help="continue the sweep in --out (same spec)"
    )
    _add_force(sweep, "the atlas file")
    sweep.set_defaults(run=_cmd_sweep)


def _add_atlas(commands):
    """The `atlas` command."""
    atlas = commands.add_parser("atlas", help="summary and figure of an atlas file")
    atlas.add_argument("file", help="atlas file (.nc or .zarr)")
    atlas.add_argument(
        "--plot", help="write heatmaps (or lines) over the grid, one column per mode"
    )
    atlas.add_argument(
        "--energy", type=_positive_float, help="sampled energy of the period panels (J)"
    )
    atlas.add_argument(
        "--select",
        action="append",
        metavar="NAME=VALUE",
        help="fix a swept parameter beyond the two drawn (repeatable)",
    )
    atlas.add_argument(
        "--quantities",
        metavar="A,B,...",
        help="variables to draw (default period,reach,first_branch_point,stable_fraction)",
    )
    atlas.set_defaults(run=_cmd_atlas)


_NUMBER_LIST_FLAGS = ("--stiffness", "--rest-angle", "--gravity", "--damping", "--torque-limit")


def _negative_values_attached(argv):
    """`argv` with a value that starts with '-' after a flag of numbers (e.g. --stiffness
    -50,-50) written as --stiffness=-50,-50, which argparse would take for an option."""
    argv = list(sys.argv[1:] if argv is None else argv)
    out = []
    for token in argv:
        if out and out[-1] in _NUMBER_LIST_FLAGS and _looks_negative(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def _looks_negative(token: str) -> bool:
    """A comma list of numbers whose first starts with '-' ("-50,-50", "-1e-3")."""
    if not str(token).startswith("-"):
        return False
    try:
        [float(part) for part in str(token).split(",")]
    except ValueError:
        return False
    return True


def main(argv=None) -> int:
    from . import interrupts
    from .errors import LsmOcpError

    previous = interrupts.raise_on_signals()
    try:
        try:
            args = _parser().parse_args(_negative_values_attached(argv))
        except SystemExit as done:  # --help, or a bad option (argparse printed why)
            return int(done.code or 0)
        try:
            with _one_line_warnings() as args.warned:
                return args.run(args)
        except (LsmOcpError, ValueError, TypeError, OSError) as exc:
            print(f"lsm-ocp {args.command}: error: {exc}", file=sys.stderr)
            return 2
    except KeyboardInterrupt:
        print("lsm-ocp: interrupted", file=sys.stderr)
        return interrupts.exit_code(interrupts.received())
    finally:
        interrupts.restore(previous)


if __name__ == "__main__":
    sys.exit(main())
