"""Tracing the families of several modes at once, one worker process per family.

Workers are processes of a standard `concurrent.futures.ProcessPoolExecutor` (started
by "spawn"). Each receives the serialized model (`MechanicalSystem.serialize`), so any
system can be traced there, a model of one's own or a `with_params` variant as well as a
built-in; families come back pickled with their model and are given the caller's system
object again. A worker that dies ends the call with an error instead of being replaced.
A stop request (SIGINT, SIGTERM) reaches every worker through an Event: each ends its
family after the current step, with stop kind INTERRUPTED, and returns it.
"""

from __future__ import annotations

import concurrent.futures
import functools
import json
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
from pathlib import Path

from . import interrupts, library
from .continuation import trace_family
from .errors import LsmOcpError
from .family import Family, StopKind
from .system import MechanicalSystem

__all__ = ["trace_families"]

_PER_MODE_PATHS = ("checkpoint", "resume")


def trace_families(system, modes=None, workers=None, **trace_options) -> list[Family]:
    """Trace the family of each mode in `modes`, `workers` families at a time.

    Parameters
    ----------
    system : MechanicalSystem, a built-in name, or a file spec "path/to/file.py:function"
    modes : linear mode numbers (1 = lowest); default all 1..n
    workers : processes (at most len(modes)); default os.cpu_count(); 1 traces the
        families one after the other in this process
    **trace_options : passed to `trace_family` (energy_max is required). `checkpoint`
        and `resume` name one file per mode: a path containing "{mode}" (and optionally
        "{name}", the system name) is formatted with it, any other path is a folder
        holding "{name}-{mode}.jsonl". A mode without a resume file starts afresh.
        `progress` may be a callable only with workers=1.

    Returns the families in the order of `modes`. An exception raised while tracing a
    mode is re-raised here, with a note naming the mode; a worker process that dies
    raises LsmOcpError. SIGINT or SIGTERM stops every family after its current step and
    returns them (stop kind INTERRUPTED; each kept in its checkpoint, if given).
    """
    system = library.load(system) if isinstance(system, str) else system
    if not isinstance(system, MechanicalSystem):
        raise TypeError(
            "system must be a MechanicalSystem, a built-in name or 'path/to/file.py:function', "
            f"got {type(system).__name__}."
        )
    modes = _checked_modes(modes, system.n)
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ValueError(f"workers must be a positive integer, got {workers!r}.")
    workers = min(len(modes), int(workers or os.cpu_count() or 1))
    options = {mode: _mode_options(trace_options, system.name, mode) for mode in modes}
    if workers == 1:
        return _trace_in_process(system, modes, options)
    if callable(trace_options.get("progress")):
        raise ValueError("a progress callable runs only in-process: pass workers=1.")
    with interrupts.deferred():
        finished = _trace_in_workers(system, modes, options, workers)
    for family in finished.values():
        _attach(family, system)
    return [finished[mode] for mode in modes if mode in finished]


def _trace_in_workers(system, modes, options, workers) -> dict:
    """{mode: Family} traced by `workers` processes; stops them all on a stop request."""
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    model = json.dumps(system.serialize())
    finished = {}
    executor = concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=context, initializer=_start_worker, initargs=(stop,)
    )
    try:
        futures = {
            executor.submit(_trace_in_worker, model, mode, options[mode]): mode for mode in modes
        }
        pending = set(futures)
        while pending:
            done, pending = concurrent.futures.wait(
                pending, timeout=0.2, return_when=concurrent.futures.FIRST_COMPLETED
            )
            for future in done:
                if not future.cancelled():
                    finished[futures[future]] = future.result()
            if interrupts.requested() and not stop.is_set():
                stop.set()  # running families end at their next step; queued ones never start
                for future in pending:
                    future.cancel()
    except concurrent.futures.process.BrokenProcessPool:
        raise LsmOcpError(
            "a worker process of trace_families died (killed, out of memory, or unable to "
            "start: workers are spawned, so the calling script must be importable, i.e. a "
            "file, not standard input, with its work under `if __name__ == '__main__':`). "
            "Use workers=1 to trace in this process."
        ) from None
    finally:
        stop.set()
        executor.shutdown(wait=True, cancel_futures=True)
    return finished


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


def _trace_in_process(system, modes, options) -> list[Family]:
    families = []
    for mode in modes:
        families.append(_trace(system, mode, options[mode]))
        if families[-1].stop.kind is StopKind.INTERRUPTED:
            break  # Ctrl-C: trace_family kept what it had; do not start the next mode
    return families


def _trace(system, mode, options) -> Family:
    """trace_family, with a note naming the mode on any exception."""
    try:
        return trace_family(system, mode, **options)
    except Exception as error:
        error.add_note(f"raised while tracing the family of mode {mode} of {system.name}")
        raise


def _attach(family: Family, system: MechanicalSystem) -> None:
    """Give a family from a worker the caller's system object (the same model, with its
    built solvers) in place of its unpickled copy."""
    family.system = system
    for mode in family.modes:
        mode.system = system


@functools.cache
def _system_in_worker(model_json: str) -> MechanicalSystem:
    """The model of a worker's task, built once per worker (its solvers cached on it)."""
    return MechanicalSystem.deserialize(json.loads(model_json))


def _trace_in_worker(model_json: str, mode: int, options: dict) -> Family:
    """Worker: trace one family of the serialized model `model_json`."""
    return _trace(_system_in_worker(model_json), mode, options)


def _start_worker(stop):
    """Worker initializer: a stop request of the parent (`stop` set) ends the trace at its
    next step; Ctrl-C goes to the parent; a worker exits as soon as its parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    interrupts.watch(stop)
    parent = multiprocessing.parent_process()
    threading.Thread(target=_exit_with, args=(parent.sentinel,), daemon=True).start()


def _exit_with(parent_sentinel):
    multiprocessing.connection.wait([parent_sentinel])
    os._exit(1)
