"""Work on a dask.distributed cluster: several families at once (`trace_families`), and
the engine under `lsm_ocp.atlas.sweep`.

Each piece of work is a pure task, (the serialized model, what to compute) -> a value,
submitted to a dask.distributed `Client`. Workers receive the model as
`MechanicalSystem.serialize` made it, never a name, so any system can be computed there:
a model of one's own or a `with_params` variant as well as a built-in. Results come back
pickled (a Family with its model) and are given the caller's system object again.

Where the work runs (`client=`):

* None (default): lsm_ocp starts a `distributed.LocalCluster` of worker *processes* on
  this machine, one single-threaded worker per core (at most one per task), listening on
  the loopback address only, without a dashboard, and shuts it down when the call ends,
  errors and interrupts included. Processes, not threads: the CasADi objects of a model
  (its Functions, solvers and buffers) are not thread-safe to share (two threads tracing
  on one system object fail with "Invalid argument" and crash the process), and CasADi
  holds the GIL, so threads would not run in parallel anyway. Workers are spawned, so a
  calling script must be importable (a file, not standard input) with its work under
  `if __name__ == "__main__":`. A worker that dies ends `trace_families` with
  LsmOcpError (the cluster does not retry the task elsewhere).
* a scheduler address ("tcp://host:8786") or a `distributed.Client`: a running cluster,
  e.g. `dask scheduler` and `dask worker ADDR --nthreads 1` on a few machines, or
  dask-jobqueue's SLURMCluster (README, "Atlases"). Its workers need the same lsm_ocp
  (and CasADi) installed; files named in the options (checkpoints) are written by the
  workers, so they must be on a file system the workers share. Each thread of a worker
  builds its own copy of the model, but one thread per worker is what runs in parallel.

A stop request of the caller (SIGINT, SIGTERM: `lsm_ocp.interrupts`) reaches every task
through a `distributed.Event`, which the tasks poll between continuation steps (at most
every half second, on the scheduler): a running trace ends after its current step, a
task that had not started returns without work.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import threading
import time
import uuid
import warnings
from pathlib import Path

from .. import interrupts
from ..continuation.family import Family, StopKind
from ..continuation.trace import trace_family
from ..errors import LsmOcpError
from ..model import library
from ..model.system import MechanicalSystem

__all__ = ["dask_client", "trace_families"]

_PER_MODE_PATHS = ("checkpoint", "resume")
_POLL = 0.1  # s between the caller's looks at its futures and at stop requests
_STOP_POLL = 0.5  # s between a task's looks at the stop Event on the scheduler


def trace_families(system, modes=None, workers=None, client=None, **trace_options) -> list[Family]:
    """Trace the family of each mode in `modes`, `workers` families at a time.

    Parameters
    ----------
    system : MechanicalSystem, a built-in name, or a file spec "path/to/file.py:function"
    modes : linear mode numbers (1 = lowest); default all 1..n
    workers : worker processes of the local cluster (at most len(modes)); default
        os.cpu_count(); 1 (without `client`) traces the families one after the other in
        this process
    client : where to trace instead of a local cluster: a dask.distributed `Client` or
        a scheduler address "tcp://host:port" (see the module docstring)
    **trace_options : passed to `trace_family` (energy_max is required). `checkpoint`
        and `resume` name one file per mode: a path containing "{mode}" (and optionally
        "{name}", the system name) is formatted with it, any other path is a folder
        holding "{name}-{mode}.jsonl". A mode without a resume file starts afresh.
        `progress` may be a callable only when tracing in this process (workers=1).

    Returns the families in the order of `modes`. An exception raised while tracing a
    mode is re-raised here, with a note naming the mode; a worker process that dies
    raises LsmOcpError. SIGINT or SIGTERM stops every family after its current step and
    returns them (stop kind INTERRUPTED; each kept in its checkpoint, if given); families
    that had not started are left out.
    """
    system = library.load(system) if isinstance(system, str) else system
    if not isinstance(system, MechanicalSystem):
        raise TypeError(
            "system must be a MechanicalSystem, a built-in name or 'path/to/file.py:function', "
            f"got {type(system).__name__}."
        )
    modes = checked_modes(modes, system.n)
    workers = check_workers(workers)
    workers = min(len(modes), int(workers or os.cpu_count() or 1))
    options = {mode: _mode_options(trace_options, system.name, mode) for mode in modes}
    if workers == 1 and client is None:
        return _trace_in_process(system, modes, options)
    if callable(trace_options.get("progress")):
        raise ValueError("a progress callable runs only in-process: pass workers=1.")
    with interrupts.deferred():
        finished = _trace_on_cluster(system, modes, options, workers, client)
    for family in finished.values():
        _attach(family, system)
    return [finished[mode] for mode in modes if mode in finished]


def _trace_on_cluster(system, modes, options, workers, client) -> dict:
    """{mode: Family} traced on a dask cluster; every task stopped on a stop request."""
    import distributed

    finished = {}
    with dask_client(client, workers, "trace_families") as dask:
        if interrupts.requested():
            return finished
        stop = StopRequest(dask)
        model = dask.scatter(json.dumps(system.serialize()), broadcast=True)
        token = uuid.uuid4().hex[:8]
        futures = {
            dask.submit(
                _trace_task,
                model,
                mode,
                options[mode],
                stop.name,
                key=f"lsm_ocp-trace-{mode}-{token}",
                pure=False,
            ): mode
            for mode in modes
        }
        try:
            for future, family in completed(futures, stop):
                if isinstance(family, distributed.KilledWorker):
                    raise LsmOcpError(_died("trace_families", "workers=1 to trace"))
                if isinstance(family, BaseException):  # with its notes, naming the mode
                    raise family.with_traceback(future.traceback())
                if family is not None:
                    finished[futures[future]] = family
        finally:
            stop.set()  # on an error, the other families end at their next step
    return finished


def completed(futures, stop: StopRequest | None = None, cancel_on_stop: bool = False):
    """(future, result) as the futures finish (`distributed.as_completed` with their
    results): the task's value, or the exception of a task that erred (KilledWorker
    for one whose workers died) or was cancelled (CancelledError). The value is kept
    as it came: a result lost with its worker later is not waited for again. On a stop
    request (`interrupts.requested()`) the `stop` Event is set once; then the futures
    still running are awaited (they end at their next step), or, with `cancel_on_stop`,
    cancelled and left out."""
    import distributed

    futures = list(futures)
    if not futures:
        return
    client = futures[0].client  # its loop, not the default client's
    pending = distributed.as_completed(
        futures, loop=client.loop, with_results=True, raise_errors=False
    )
    while not pending.is_empty():
        batch = pending.next_batch(block=False)
        for future, result in batch:
            yield future, future.exception() if future.status == "error" else result
        if interrupts.requested() and stop is not None and not stop.is_set():
            stop.set()
            if cancel_on_stop:
                client.cancel([f for f in futures if not f.done()])
                return
        if not batch:
            time.sleep(_POLL)


def check_workers(workers):
    """`workers` (None, or a positive integer); ValueError otherwise."""
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ValueError(f"workers must be a positive integer, got {workers!r}.")
    return workers


# -- the cluster ---------------------------------------------------------------------------


@contextlib.contextmanager
def dask_client(client=None, workers=None, caller="lsm_ocp", deaths_allowed=0):
    """A dask.distributed Client for the block: `client` itself (a Client, left open),
    one connected to the scheduler address `client` (closed at the end), or, for None,
    a new LocalCluster of `workers` single-threaded worker processes on 127.0.0.1
    (default os.cpu_count()), without a dashboard, shut down at the end, whose scheduler
    runs a task again after its worker died up to `deaths_allowed` times (dask's
    `allowed-failures`; a given cluster keeps its own). LsmOcpError if the cluster
    cannot be started or reached."""
    import distributed

    if isinstance(client, distributed.Client):
        _check_threads(client)
        yield client
        return
    if isinstance(client, str):
        try:
            connected = distributed.Client(client, timeout="15s")
        except (OSError, TimeoutError, ValueError) as error:
            raise LsmOcpError(
                f"cannot reach the dask scheduler at {client} ({error}). Start one "
                "(`dask scheduler`, and workers: `dask worker ADDRESS --nthreads 1`) or "
                "leave the address out to use a local cluster."
            ) from None
        try:
            _check_threads(connected)
            yield connected
        finally:
            connected.close()
        return
    if client is not None:
        raise TypeError(
            f"client must be a distributed.Client or a scheduler address, got {client!r}."
        )
    with _local_cluster(workers or os.cpu_count() or 1, caller, deaths_allowed) as cluster:
        connected = distributed.Client(cluster)
        try:
            yield connected
        finally:
            connected.close()


@contextlib.contextmanager
def _local_cluster(workers: int, caller: str, deaths_allowed: int):
    import dask
    import distributed

    settings = {
        # a task whose worker died runs again elsewhere this many times, then KilledWorker
        "distributed.scheduler.allowed-failures": int(deaths_allowed),
        # a worker holds the task it runs and no queued one, so that a dying worker takes
        # only its own task with it
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with dask.config.set(settings), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. "Port 8787 is already in use"
        try:
            cluster = distributed.LocalCluster(
                n_workers=int(workers),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.CRITICAL,
                preload=[__name__],
            )
        except (RuntimeError, OSError, TimeoutError) as error:
            if interrupts.requested():
                raise KeyboardInterrupt from None
            raise LsmOcpError(
                _died(caller, "workers=1 to work") + f" ({type(error).__name__}: {error})"
            ) from None
    try:
        yield cluster
    finally:
        cluster.close()


def _died(caller: str, instead: str) -> str:
    return (
        f"a worker process of {caller} died (killed, out of memory, or unable to start: "
        "workers are spawned, so the calling script must be importable, i.e. a file, not "
        "standard input, with its work under `if __name__ == '__main__':`). Use "
        f"{instead} in this process."
    )


def _check_threads(client) -> None:
    threads = set(client.nthreads().values())
    if any(count > 1 for count in threads):
        warnings.warn(
            f"the dask workers have {max(threads)} threads each: lsm_ocp gives each thread "
            "its own model (CasADi objects are not thread-safe), but CasADi holds the GIL, "
            "so only one task per worker runs at a time. Start workers with --nthreads 1.",
            stacklevel=4,
        )


def dask_setup(worker) -> None:
    """Preload of lsm_ocp's local workers: Ctrl-C in the terminal reaches the whole
    process group, and is the caller's to handle (it stops the tasks through the Event)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class StopRequest:
    """The caller's side of the stop Event the tasks watch (`task_stop`)."""

    def __init__(self, client):
        import distributed

        self.name = f"lsm_ocp-stop-{uuid.uuid4().hex}"
        self._event = distributed.Event(self.name, client=client)
        self._set = False

    def set(self) -> None:
        if not self._set:
            self._set = True
            with contextlib.suppress(Exception):  # the scheduler may be gone already
                self._event.set()

    def is_set(self) -> bool:
        return self._set


# -- the worker's side -----------------------------------------------------------------------

_local = threading.local()  # per worker thread: its models and the running task's stop Event
_watching = []


class _TaskStop:
    """What `interrupts.requested()` sees in a worker: the stop Event of the task this
    thread runs, looked up on the scheduler at most every _STOP_POLL seconds."""

    def is_set(self) -> bool:
        task = getattr(_local, "stop", None)
        if task is None:
            return False
        event, checked, value = task
        now = time.monotonic()
        if not value and now - checked >= _STOP_POLL:
            try:
                value = bool(event.is_set())
            except Exception:  # the scheduler cannot be reached: stop
                value = True
            _local.stop = (event, now, value)
        return value


@contextlib.contextmanager
def task_stop(name: str | None):
    """Within a worker's task: `interrupts.requested()` becomes true once the caller sets
    the Event `name` (None: never). Yields a callable telling whether it is set now."""
    if not _watching:
        interrupts.watch(_TaskStop())
        _watching.append(True)
    if name is None:
        _local.stop = None
    else:
        import distributed

        _local.stop = (distributed.Event(name), -math.inf, False)
    try:
        yield lambda: _TaskStop().is_set()
    finally:
        _local.stop = None


def worker_system(model_json: str, system: MechanicalSystem | None = None) -> MechanicalSystem:
    """The model of a task, deserialized once per worker thread (its solvers cached on
    it; a thread never shares CasADi objects with another). A `system` given is taken as
    this thread's model of `model_json` (its serialized form), for work done in-process."""
    systems = getattr(_local, "systems", None)
    if systems is None:
        systems = _local.systems = {}
    if system is not None:
        systems[model_json] = system
    if model_json not in systems:
        if len(systems) >= 4:
            systems.pop(next(iter(systems)))
        systems[model_json] = MechanicalSystem.deserialize(json.loads(model_json))
    return systems[model_json]


def _trace_task(model_json: str, mode: int, options: dict, stop_name: str | None):
    """Worker: the family of `mode` of the serialized model, or None when the caller had
    asked to stop before the task started."""
    with task_stop(stop_name) as stopped:
        if stopped():
            return None
        return _trace(worker_system(model_json), mode, options)


# -- shared with the in-process path ------------------------------------------------------------


def checked_modes(modes, n) -> list[int]:
    modes = list(range(1, n + 1)) if modes is None else list(modes)
    if not modes:
        raise ValueError("modes is empty: give at least one mode number.")
    bad = [m for m in modes if isinstance(m, bool) or int(m) != m or not 1 <= m <= n]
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
