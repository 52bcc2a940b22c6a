"""SIGINT and SIGTERM during long work: a request to stop at the next safe point.

Inside `deferred()` the two signals only record that a stop was asked for; long loops
(the continuation, the sweep of several families) call `requested()` between steps and
end with what they have, so no signal lands inside CasADi, IPOPT, CVODES or a file write
(where it would surface as a failed solve, a false stop reason or a torn record). A
second SIGINT inside `deferred()` raises KeyboardInterrupt at once, for a user who does
not want to wait for the current step. Outside the main thread signals cannot be
handled, and `deferred()` changes nothing.

Worker processes watch an `Event` of their parent too (`watch`), so one request stops
every family of a parallel trace at its next step. A command-line program handles the
two signals from its first statement on: `exit_at_once` (one line and the exit code)
until `raise_on_signals` takes over.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

__all__ = [
    "deferred",
    "exit_at_once",
    "exit_code",
    "raise_on_signals",
    "received",
    "requested",
    "restore",
    "watch",
]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_state = {"depth": 0, "received": None, "events": []}


def _record(signum, frame):
    if signum == signal.SIGINT and _state["received"] == signal.SIGINT:
        raise KeyboardInterrupt  # asked twice: stop now
    _state["received"] = signum


@contextlib.contextmanager
def deferred():
    """Within the block, SIGINT and SIGTERM set `requested()` instead of raising.
    Re-entrant; the previous handlers are restored when the outermost block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _state["depth"] == 0:
        _state["received"] = None
        previous = {s: signal.signal(s, _record) for s in _SIGNALS}
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        if _state["depth"] == 0:
            for signum, handler in previous.items():
                signal.signal(signum, handler)


def _raise(signum, frame):
    _state["received"] = signum
    raise KeyboardInterrupt


def raise_on_signals() -> dict:
    """For a command-line program: SIGINT and SIGTERM raise KeyboardInterrupt (outside
    `deferred()`), `received()` telling which; the program maps it to `exit_code`.
    Returns the previous handlers, for `restore`."""
    _state["received"] = None
    return {signum: signal.signal(signum, _raise) for signum in _SIGNALS}


def exit_at_once() -> None:
    """For the first lines of a command-line program (`python -m lsm_ocp`), before its
    imports: SIGINT and SIGTERM end the process with one line on stderr and the exit
    code `exit_code` (SystemExit, no traceback) until `raise_on_signals` takes over."""
    for signum in _SIGNALS:
        signal.signal(signum, _exit)


def _exit(signum, frame):
    sys.stderr.write("lsm-ocp: interrupted\n")
    raise SystemExit(exit_code(signum))


def restore(handlers: dict) -> None:
    """Put back the signal handlers `raise_on_signals` replaced."""
    for signum, handler in handlers.items():
        signal.signal(signum, handler)


def watch(event) -> None:
    """Also count `event.is_set()` (e.g. a multiprocessing Event) as a stop request."""
    _state["events"].append(event)


def requested() -> bool:
    """Whether a stop was asked for (a signal in `deferred()`, or a watched event)."""
    return _state["received"] is not None or any(e.is_set() for e in _state["events"])


def received() -> int | None:
    """The signal number that asked for the last stop (kept after `deferred()` ends)."""
    return _state["received"]


def exit_code(signum: int | None) -> int:
    """The shell's exit code for a process ended by `signum`: 130 for SIGINT, 143 for
    SIGTERM (128 + the signal number)."""
    return 128 + int(signum or signal.SIGINT)
