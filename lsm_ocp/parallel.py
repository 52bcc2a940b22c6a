"""Tracing the families of several modes at once, one worker process per family.

CasADi objects do not pickle, so a worker receives the system's identity and rebuilds
it: a built-in system by its `MechanicalSystem.describe()` record (`library.rebuild`),
a system of one's own by its file spec `path/to/file.py:function` (`library.load`).
Workers are started with the "spawn" method and return their `Family` without the
system object; the caller's system is attached again.
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
from pathlib import Path

import numpy as np

from . import library
from .continuation import Family, trace_family
from .system import MechanicalSystem

__all__ = ["trace_families"]

_PER_MODE_PATHS = ("checkpoint", "resume")


def trace_families(system, modes=None, workers=None, **trace_options) -> list[Family]:
    """Trace the family of each mode in `modes`, `workers` families at a time.

    Parameters
    ----------
    system : MechanicalSystem, a built-in name, or a file spec "path/to/file.py:function"
        In worker processes a MechanicalSystem must be a built-in (`library.names()`,
        any parameter values); any other system needs its file spec, or workers=1.
    modes : linear mode numbers (1 = lowest); default all 1..n
    workers : processes (at most len(modes)); default os.cpu_count(); 1 traces the
        families one after the other in this process
    **trace_options : passed to `trace_family` (energy_max is required). `checkpoint`
        and `resume` name one file per mode: a path containing "{mode}" (and optionally
        "{name}", the system name) is formatted with it, any other path is a folder
        holding "{name}-{mode}.jsonl". A mode without a resume file starts afresh.
        `progress` may be a callable only with workers=1.

    Returns the families in the order of `modes`. An exception raised while tracing a
    mode is re-raised here, with a note naming the mode. Ctrl-C stops every worker
    and returns the families already finished (each running one is kept up to its
    last accepted step in its checkpoint, if given).
    """
    system_object = library.load(system) if isinstance(system, str) else system
    modes = _checked_modes(modes, system_object.n)
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}.")
    workers = min(len(modes), int(workers or os.cpu_count() or 1))
    options = {mode: _mode_options(trace_options, system_object.name, mode) for mode in modes}
    if workers == 1:
        return _trace_in_process(system_object, modes, options)
    if callable(trace_options.get("progress")):
        raise ValueError("a progress callable runs only in-process: pass workers=1.")
    identity = json.dumps(_identity(system))
    tasks = [(identity, mode, options[mode]) for mode in modes]
    finished = {}
    pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_start_worker)
    try:
        for family in pool.imap_unordered(_trace_in_worker, tasks):
            family._system_object = system_object
            finished[family.mode] = family
    except KeyboardInterrupt:
        pass
    finally:
        pool.terminate()
        pool.join()
    return [finished[mode] for mode in modes if mode in finished]


def _checked_modes(modes, n) -> list[int]:
    modes = list(range(1, n + 1)) if modes is None else list(modes)
    if not modes:
        raise ValueError("modes is empty: give at least one mode number.")
    bad = [m for m in modes if int(m) != m or not 1 <= m <= n]
    if bad:
        raise ValueError(f"modes must be integers from 1 to {n}, got {bad}.")
    if len(set(modes)) != len(modes):
        raise ValueError(f"modes has repeats: {modes}.")
    return [int(m) for m in modes]


def _mode_options(trace_options, name, mode) -> dict:
    """trace_options with `checkpoint` and `resume` turned into this mode's file."""
    options = dict(trace_options)
    for key in _PER_MODE_PATHS:
        if options.get(key) is None:
            continue
        text = str(options[key])
        if "{mode}" in text:
            path = Path(text.format(mode=mode, name=name))
        else:
            path = Path(text) / f"{name}-{mode}.jsonl"
        options[key] = path
    if options.get("resume") is not None and not options["resume"].exists():
        options["resume"] = None
    return options


def _identity(system):
    """What a worker rebuilds `system` from: a file spec (str) or a describe() record."""
    if isinstance(system, str):
        if ":" in system and system not in library.names():
            path, _, function = system.rpartition(":")
            return f"{Path(path).resolve()}:{function}"
        return system
    if isinstance(system, MechanicalSystem) and _is_built_in(system):
        return system.describe()
    raise ValueError(
        f"{getattr(system, 'name', system)!r} is not a built-in system, so worker processes "
        "cannot rebuild it (CasADi objects do not pickle): pass a built-in name, or the "
        "file spec 'path/to/file.py:function' that builds it, or use workers=1 to trace "
        "in this process."
    )


def _is_built_in(system: MechanicalSystem, points: int = 3) -> bool:
    """Whether `library.rebuild(system.describe())` is this very model (M and V agree
    at random configurations)."""
    if system.name not in library.names():
        return False
    rebuilt = library.rebuild(system.describe())
    if rebuilt.n != system.n or rebuilt.param_names != system.param_names:
        return False
    params = system.param_vector()
    for q in np.random.default_rng(0).uniform(-np.pi, np.pi, (points, system.n)):
        same_M = np.allclose(rebuilt.M(q, params).full(), system.M(q, params).full())
        if not same_M or not np.isclose(float(rebuilt.V(q, params)), float(system.V(q, params))):
            return False
    return True


def _trace_in_process(system, modes, options) -> list[Family]:
    families = []
    for mode in modes:
        families.append(_trace(system, mode, options[mode]))
        if families[-1].stop_reason.startswith("interrupted"):
            break  # Ctrl-C: trace_family kept what it had; do not start the next mode
    return families


def _trace(system, mode, options) -> Family:
    """trace_family, with a note naming the mode on any exception."""
    try:
        return trace_family(system, mode, **options)
    except Exception as error:
        error.add_note(f"raised while tracing the family of mode {mode} of {system.name}")
        raise


@functools.cache
def _system_in_worker(identity: str):
    """The system of a JSON identity, built once per worker (with its solvers, cached)."""
    identity = json.loads(identity)
    return library.load(identity) if isinstance(identity, str) else library.rebuild(identity)


def _trace_in_worker(task) -> Family:
    """Worker: trace one family of the system with this identity (JSON)."""
    identity, mode, options = task
    family = _trace(_system_in_worker(identity), mode, options)
    family._system_object = None  # CasADi objects do not pickle
    return family


def _start_worker():
    """Worker initializer: Ctrl-C goes to the parent, which stops the workers; and a
    worker exits as soon as its parent is gone (killed), instead of tracing on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True).start()


def _exit_with(parent_sentinel):
    multiprocessing.connection.wait([parent_sentinel])
    os._exit(1)
