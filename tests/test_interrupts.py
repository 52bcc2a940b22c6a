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


def _kill_self(*_, **__):
    os.kill(os.getpid(), signal.SIGINT)


def _final_save_kills(monkeypatch):
    from lsm_ocp.continuation.recorder import Recorder

    save = Recorder.save

    def killing(self, family):
        save(self, family)
        if family.stop.kind is not StopKind.NOT_STARTED:  # the save of the finished trace
            _kill_self()

    monkeypatch.setattr(Recorder, "save", killing)


def _close_kills(monkeypatch):
    from lsm_ocp.continuation.recorder import Recorder

    monkeypatch.setattr(Recorder, "close", _kill_self)


def _figure_kills(monkeypatch):
    import lsm_ocp.viz.plot

    figure = lsm_ocp.viz.plot.family_figure
    monkeypatch.setattr(
        lsm_ocp.viz.plot, "family_figure", lambda *a, **k: (figure(*a, **k), _kill_self())
    )


SHORT = ("double-pendulum-s1", 1, 0.3)  # 34 modes, a second or two


@pytest.fixture(scope="module")
def short_family(systems):
    name, mode, energy_max = SHORT
    return trace_family(systems(name), mode, energy_max, progress=False)


@pytest.mark.parametrize(
    "phase", [_final_save_kills, _close_kills, _figure_kills], ids=["save", "close", "figure"]
)
def test_sigint_after_the_last_step_says_the_family_is_complete_and_exits_130(
    short_family, tmp_path, monkeypatch, capsys, phase
):
    """A SIGINT in the last phase of `family` (the final save, closing, the figure) is
    not ignored: exit 130, the line says the family and its file are complete (and they
    are: the uninterrupted run, stop REACHED)."""
    from lsm_ocp.cli import main

    name, mode, energy_max = SHORT
    out, figure = tmp_path / "family.jsonl", tmp_path / "family.png"
    phase(monkeypatch)
    arguments = ["family", name, "--mode", str(mode), "--energy-max", str(energy_max)]
    assert main([*arguments, "--out", str(out), "--plot", str(figure)]) == 130
    err = capsys.readouterr().err
    assert (
        "lsm-ocp family: interrupted after the family was complete; the file is complete "
        f"({len(short_family)} modes in {out})"
    ) in err
    saved = load_family(out)
    assert saved.stop.kind is StopKind.REACHED
    np.testing.assert_array_equal(saved.energies, short_family.energies)
    assert figure.stat().st_size > 0


def test_sigint_before_the_first_mode_keeps_the_header_and_resume_completes(
    short_family, tmp_path, monkeypatch, capsys
):
    """A SIGINT as the trace starts (its Recorder made, no mode yet) ends `family` with
    exit 130 and a file of 0 modes, not an IndexError; --resume then traces it all."""
    from lsm_ocp.cli import main
    from lsm_ocp.continuation.recorder import Recorder

    name, mode, energy_max = SHORT
    out = tmp_path / "family.jsonl"
    arguments = ["family", name, "--mode", str(mode), "--energy-max", str(energy_max)]
    start = Recorder.__init__
    monkeypatch.setattr(
        Recorder, "__init__", lambda self, *a, **k: (start(self, *a, **k), _kill_self())[0]
    )
    assert main([*arguments, "--out", str(out)]) == 130
    assert f"0 modes in {out}" in capsys.readouterr().err
    saved = load_family(out)
    assert len(saved) == 0 and saved.stop.kind is StopKind.INTERRUPTED
    monkeypatch.setattr(Recorder, "__init__", start)
    assert main([*arguments, "--out", str(out), "--resume"]) == 0
    np.testing.assert_array_equal(load_family(out).energies, short_family.energies)


SIGINT_ON_IMPORT = """
import os, signal, sys

class SigintOnImport:
    \"\"\"Sends SIGINT to this process as the module named in the environment is imported.\"\"\"

    def find_spec(self, name, path=None, target=None):
        if name == os.environ["SIGINT_ON_IMPORT"]:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
        return None

sys.meta_path.insert(0, SigintOnImport())
"""


@pytest.mark.parametrize("module", ["lsm_ocp.cli", "argparse", "lsm_ocp.errors"])
def test_sigint_during_the_imports_of_the_cli_exits_130_with_one_line(tmp_path, module):
    """SIGINT sent from an import hook (a sitecustomize) as `python -m lsm_ocp` imports
    `module`: before the command's handlers (lsm_ocp.cli, argparse) or as `main`
    installs them (lsm_ocp.errors): exit 130 and one line, no KeyboardInterrupt
    traceback."""
    (tmp_path / "sitecustomize.py").write_text(SIGINT_ON_IMPORT)
    paths = [str(tmp_path), os.environ.get("PYTHONPATH", "")]
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join(paths), "SIGINT_ON_IMPORT": module}
    run = subprocess.run(
        _cli("systems"), capture_output=True, text=True, env=environment, timeout=60
    )
    assert run.returncode == 130, run.stderr
    assert run.stderr == "lsm-ocp: interrupted\n"
    assert run.stdout == ""


SWEEP_SPEC = """
system = "double-pendulum-s1"
modes = [1]
energy_max = 0.2
[grid]
stiffness = [10.0]
"""


VARY = ["--param", "stiffness", "--to", "12"]  # what `vary` needs besides --energy


@pytest.mark.parametrize(
    ("command", "out"),
    [
        (["family", "double-pendulum-s1", "--energy-max", "0.3"], "missing.jsonl"),
        (["vary", "double-pendulum-s1", "--energy", "2", *VARY], "missing.jsonl"),
        (["sweep", "{spec}", "--workers", "1"], "missing.nc"),
    ],
    ids=["family", "vary", "sweep"],
)
def test_resume_of_a_file_that_does_not_exist_is_refused_alike(tmp_path, capsys, command, out):
    """One rule for every command that takes --resume: a missing file is refused with
    the same words (exit 2), and no run is started (no file written)."""
    from lsm_ocp.cli import main

    spec, out = tmp_path / "spec.toml", tmp_path / out
    spec.write_text(SWEEP_SPEC)
    arguments = [part.format(spec=spec) for part in command]
    assert main([*arguments, "--out", str(out), "--resume"]) == 2
    assert capsys.readouterr().err == (
        f"lsm-ocp {command[0]}: error: cannot resume: {out} does not exist, so there is no "
        "run to continue. Give the file of the run to continue, or start a new run without "
        "--resume (resume=False).\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == ["spec.toml"]


@pytest.mark.parametrize(
    "command",
    [
        ["family", "double-pendulum-s1", "--out", "{d}/f.jsonl"],
        ["vary", "double-pendulum-s1", "--energy", "2", *VARY, "--out", "{d}/f.jsonl"],
        ["sweep", "{d}/spec.toml"],
    ],
    ids=["family", "vary", "sweep"],
)
def test_resume_with_force_is_refused_alike(tmp_path, capsys, command):
    from lsm_ocp.cli import main

    (tmp_path / "spec.toml").write_text(SWEEP_SPEC)
    arguments = [part.format(d=tmp_path) for part in command]
    assert main([*arguments, "--resume", "--force"]) == 2
    assert capsys.readouterr().err == (
        f"lsm-ocp {command[0]}: error: --resume and --force exclude each other: --resume "
        "keeps the file and continues it, --force replaces it with a new run; give one of "
        "them.\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]


def test_a_sweep_resume_needs_its_file(tmp_path):
    with pytest.raises(ValueError, match="resume continues the sweep in out: give out"):
        lsm_ocp.sweep("double-pendulum-s1", {"stiffness": [10.0]}, energy_max=0.2, resume=True)
    with pytest.raises(lsm_ocp.FileError, match=r"cannot resume: .*missing\.nc does not exist"):
        lsm_ocp.sweep(
            "double-pendulum-s1",
            {"stiffness": [10.0]},
            energy_max=0.2,
            out=tmp_path / "missing.nc",
            resume=True,
        )


def test_sigint_as_the_sweep_writes_its_last_file_says_it_is_complete(
    tmp_path, monkeypatch, capsys
):
    """The same rule for `sweep`: a SIGINT as the sweep writes its atlas file with every
    cell is said (exit 130), and the file holds every cell."""
    from lsm_ocp.cli import main
    from lsm_ocp.scale.sweep import _Sweep

    spec, out = tmp_path / "spec.toml", tmp_path / "atlas.nc"
    spec.write_text(SWEEP_SPEC)
    write, sent = _Sweep.write, []

    def killing(self):  # once, at the first write holding every cell
        write(self)
        if len(self.records) == len(self.tasks) and not sent:
            sent.append(_kill_self())

    monkeypatch.setattr(_Sweep, "write", killing)
    assert main(["sweep", str(spec), "--workers", "1", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert (
        f"lsm-ocp sweep: interrupted after the sweep was complete; the file is complete ({out})"
        in err
    )
    assert lsm_ocp.load_atlas(out).complete


def test_regulate_checks_its_save_file_before_the_work(tmp_path, monkeypatch, capsys):
    """As every command's outputs: an existing --save file is refused before any solve."""
    from lsm_ocp.cli import main

    saved = tmp_path / "reg.json"
    saved.write_text("kept\n")

    def solve_mode(*_, **__):
        raise AssertionError("the mode was solved before the output was checked")

    monkeypatch.setattr(lsm_ocp, "solve_mode", solve_mode)
    arguments = ["regulate", "double-pendulum-s1", "--damping", "0.05", "--save", str(saved)]
    assert main(arguments) == 2
    assert f"{saved} exists" in capsys.readouterr().err
    assert saved.read_text() == "kept\n"


def test_a_sweep_interrupted_before_any_family_says_to_run_it_again(tmp_path, monkeypatch, capsys):
    """Nothing finished, nothing written (no atlas, no journal): the line says to run it
    again without --resume (which would be refused), and that run completes."""
    from lsm_ocp.cli import main
    from lsm_ocp.scale import sweep

    spec, out = tmp_path / "spec.toml", tmp_path / "atlas.nc"
    spec.write_text(SWEEP_SPEC)
    worker_system = sweep.worker_system
    monkeypatch.setattr(sweep, "worker_system", lambda *a: (_kill_self(), worker_system(*a)))
    arguments = ["sweep", str(spec), "--workers", "1", "--out", str(out)]
    assert main(arguments) == 130
    assert capsys.readouterr().err.endswith(
        f"lsm-ocp sweep: interrupted: no family finished, nothing written to {out} (run it "
        "again, without --resume)\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == [
        "spec.toml"
    ]
    monkeypatch.setattr(sweep, "worker_system", worker_system)
    assert main([*arguments, "--resume"]) == 2
    assert main(arguments) == 0


TORN = ("double-pendulum-s1", 1, 3.0, 0.1)  # 41 modes, about 1.5 s


@pytest.fixture(scope="module")
def torn_reference(systems, tmp_path_factory):
    """(checkpoint lines, family) of the uninterrupted trace of TORN."""
    name, mode, energy_max, max_step = TORN
    path = tmp_path_factory.mktemp("torn") / "family.jsonl"
    family = trace_family(systems(name), mode, energy_max, max_step=max_step,
                          checkpoint=path, progress=False)  # fmt: skip
    return path.read_text().splitlines(keepends=True), family


def _cut(lines, mode_number, where):
    """The checkpoint as a write cut short leaves it: up to mode `mode_number`'s line
    (line 2 n - 1: the header, then (mode, update) pairs), then `where`: "no update"
    (its update not written), "half update", or "half mode" (the mode line torn)."""
    k = 2 * mode_number - 1
    assert '"mode"' in lines[k][:12] and '"update"' in lines[k + 1][:12]
    if where == "half mode":
        return "".join(lines[:k]) + lines[k][: len(lines[k]) // 2]
    tail = lines[k + 1][: len(lines[k + 1]) // 2] if where == "half update" else ""
    return "".join(lines[: k + 1]) + tail


@pytest.mark.parametrize("where", ["no update", "half update", "half mode"])
@pytest.mark.parametrize("mode_number", [2, 12])
def test_a_resume_from_a_write_cut_short_is_the_uninterrupted_run(
    systems, torn_reference, tmp_path, mode_number, where
):
    """A kill (or a full disk) can cut a save's one write anywhere: the file then ends
    with a mode line without its update, or a torn line. Resuming it gives the
    uninterrupted run to the last digit; the mode whose update is missing counts as not
    saved (it was saved with the step state before it)."""
    lines, reference = torn_reference
    name, mode, energy_max, _ = TORN
    path = tmp_path / "family.jsonl"
    path.write_text(_cut(lines, mode_number, where))
    assert len(load_family(path)) == mode_number - 1
    resumed = trace_family(systems(name), mode, energy_max, checkpoint=path, resume=path,
                           progress=False)  # fmt: skip
    for family in (resumed, load_family(path)):
        assert family.stop.kind is StopKind.REACHED and len(family) == len(reference)
        np.testing.assert_array_equal(family.energies, reference.energies)
        for again, first in zip(family.modes, reference.modes, strict=True):
            np.testing.assert_array_equal(again.unknowns, first.unknowns)
