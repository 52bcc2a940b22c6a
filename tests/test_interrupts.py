"""SIGINT and SIGTERM at any moment end a trace as "interrupted", never with a false stop
reason, a lost special point or a torn file, and resuming gives the uninterrupted run."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import lsm_ocp
from lsm_ocp import StopKind, load_family, trace_family

# pendulum-5-paper family 2 to 3 J has a branch point at 1.983 J; about 1.5 s of work
SYSTEM, MODE, ENERGY_MAX, MAX_STEP = "pendulum-5-paper", 2, 3.0, 0.05
CLI = [
    "family",
    SYSTEM,
    "--mode",
    str(MODE),
    "--energy-max",
    str(ENERGY_MAX),
    "--max-step",
    str(MAX_STEP),
]


@pytest.fixture(scope="module")
def uninterrupted(systems):
    family = trace_family(systems(SYSTEM), MODE, ENERGY_MAX, max_step=MAX_STEP, progress=False)
    assert family.stop.kind is StopKind.REACHED and len(family.branch_points) == 1
    return family


def assert_same_run(family, reference):
    assert family.stop.kind is StopKind.REACHED
    np.testing.assert_allclose(family.energies, reference.energies, rtol=0, atol=1e-10)
    np.testing.assert_allclose(family.brake_points, reference.brake_points, rtol=0, atol=1e-9)
    np.testing.assert_allclose(family.branch_points, reference.branch_points, atol=1e-9)
    assert family.folds == reference.folds


def assert_clean_file(path):
    """Readable, and no mode stored twice (a record written again after an interrupt)."""
    saved = load_family(path)
    keys = [(m.energy, m.period) for m in saved.modes]
    assert len(set(keys)) == len(keys)
    return saved


@pytest.mark.parametrize("delay", [0.0, 0.35, 0.7, 1.1])
def test_sigint_in_process_then_resume(systems, uninterrupted, tmp_path, delay):
    system = systems(SYSTEM)
    path = tmp_path / "family.jsonl"
    previous = signal.signal(signal.SIGINT, lambda *_: None)  # a late signal: ignored
    timer = threading.Timer(delay, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        partial = trace_family(
            system, MODE, ENERGY_MAX, max_step=MAX_STEP, checkpoint=path, progress=False
        )
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    if partial.stop.kind is StopKind.REACHED:  # finished before the signal: all of it
        assert_same_run(partial, uninterrupted)
        return
    assert partial.stop.kind is StopKind.INTERRUPTED
    assert "interrupted by SIGINT" in partial.stop_reason
    assert len(partial) < len(uninterrupted)
    saved = assert_clean_file(path)
    assert len(saved) == len(partial) and saved.stop.kind is StopKind.INTERRUPTED
    resumed = trace_family(system, MODE, ENERGY_MAX, checkpoint=path, resume=path, progress=False)
    assert_same_run(resumed, uninterrupted)
    assert_same_run(load_family(path), uninterrupted)


def _cli(*arguments):
    return [sys.executable, "-m", "lsm_ocp", *arguments]


@pytest.mark.parametrize(
    ("signum", "delay"), [(signal.SIGINT, 0.0), (signal.SIGINT, 1.2), (signal.SIGTERM, 1.2)]
)
def test_signals_through_the_cli_then_resume(uninterrupted, tmp_path, signum, delay):
    """Exit code 130 (SIGINT) or 143 (SIGTERM), one line and no traceback, at start-up
    (imports, model building: right after the command took its lock) as well as during
    the trace; --resume then completes it."""
    out = tmp_path / "family.jsonl"
    process = subprocess.Popen(
        _cli(*CLI, "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    lock = tmp_path / ".family.jsonl.lock"
    deadline = time.monotonic() + 30
    while not lock.exists() and time.monotonic() < deadline:
        time.sleep(0.005)  # the lock is taken once the CLI handles signals, before any work
    time.sleep(delay)
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    if process.returncode == 0:  # finished first (a fast machine): nothing to resume
        assert_same_run(load_family(out), uninterrupted)
        return
    assert process.returncode == 128 + signum
    assert "Traceback" not in err and "interrupted" in err
    resume = ["--resume"] if out.exists() else []  # none if stopped before the trace began
    if out.exists():
        assert_clean_file(out)
    done = subprocess.run(
        _cli(*CLI, "--out", str(out), *resume), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert_same_run(load_family(out), uninterrupted)


def test_a_second_sigint_stops_at_once_and_the_file_stays_readable(systems, tmp_path):
    """The first SIGINT asks for a stop after the step, a second one raises
    KeyboardInterrupt at once; what was written is still a readable family."""
    path = tmp_path / "family.jsonl"
    sent = []

    def impatient(family):
        if len(family) == 10 and not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        trace_family(
            systems(SYSTEM),
            MODE,
            ENERGY_MAX,
            max_step=MAX_STEP,
            checkpoint=path,
            progress=impatient,
        )
    assert len(assert_clean_file(path)) == 10


def test_the_package_imports_without_casadi():
    """`import lsm_ocp` and the CLI module load no CasADi, so signals are handled before
    the heavy imports start."""
    code = "import sys, lsm_ocp, lsm_ocp.cli; print('casadi' in sys.modules)"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.stdout.strip() == "False"
    assert lsm_ocp.trace_family is trace_family
