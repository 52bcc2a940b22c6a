"""The file formats: every field survives a round trip, torn and foreign files are
handled, newer versions are refused, the model travels with the file."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

import lsm_ocp
from lsm_ocp import FileError, Mode, load_family, trace_family
from lsm_ocp.io.files import FORMAT_VERSION, check_writable, locked, read_records


@pytest.fixture(scope="module")
def heavier():
    """A double pendulum with a builder argument that is not a param (mass = 0.5 kg)."""
    return lsm_ocp.library.double_pendulum("s1", mass=0.5)


@pytest.fixture(scope="module")
def traced(heavier, tmp_path_factory):
    path = tmp_path_factory.mktemp("io") / "heavier.jsonl"
    return path, trace_family(heavier, 1, 1.0, checkpoint=path, progress=False)


def test_every_family_field_survives_a_round_trip(traced):
    path, family = traced
    loaded = load_family(path)
    assert loaded.to_dict() == json.loads(json.dumps(family.to_dict()))
    assert loaded.stop == family.stop and loaded.stop.kind is lsm_ocp.StopKind.REACHED
    for mine, theirs in zip(loaded.modes, family.modes, strict=True):
        np.testing.assert_array_equal(mine.unknowns, theirs.unknowns)
        assert mine.verification == theirs.verification and mine.mesh == theirs.mesh
        assert mine.system is loaded.system


def test_the_stored_model_is_the_model_not_a_name(traced, heavier):
    """The loaded family re-solves with its own model (mass 0.5), not the built-in one of
    the same name (mass 1): the period at 0.4 J is that of a direct solve on `heavier`."""
    path, _ = traced
    loaded = load_family(path)
    assert not loaded.system.differences(heavier)
    direct = lsm_ocp.solve_mode(heavier, 1, 0.4)
    built_in = lsm_ocp.solve_mode(lsm_ocp.library.get("double-pendulum-s1"), 1, 0.4)
    again = loaded.mode_at(0.4)
    assert again.verified
    assert again.period == pytest.approx(direct.period, rel=1e-9)
    assert abs(built_in.period - direct.period) > 1e-3  # the two models really differ
    with pytest.raises(FileError, match="not that model"):
        loaded.mode_at(0.4, system=lsm_ocp.library.get("double-pendulum-s1"))


def test_a_mode_file_carries_its_model(tmp_path, heavier):
    mode = lsm_ocp.solve_mode(heavier, 2, 0.3)
    path = tmp_path / "mode.json"
    mode.save(path)
    loaded = Mode.load(path)
    assert not loaded.system.differences(heavier)
    assert loaded.period == mode.period and loaded.verification == mode.verification
    with pytest.raises(FileError, match="parameter values differ: stiffness"):
        Mode.load(path, system=heavier.with_params(stiffness=30.0))
    with pytest.raises(FileError, match="holds 1 modes"):
        mode.save(path)
    mode.save(path, overwrite=True)


def test_a_torn_last_line_is_dropped_and_a_torn_middle_named(traced, tmp_path):
    path, family = traced
    lines = path.read_text().splitlines(keepends=True)
    torn = tmp_path / "torn.jsonl"
    torn.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    assert len(load_family(torn)) == len(family)  # only the last update record was torn
    broken = tmp_path / "broken.jsonl"
    broken.write_text("".join(lines[:3]) + lines[3][:40] + "\n" + "".join(lines[4:]))
    with pytest.raises(FileError, match=r"broken.jsonl: line 4 is not valid JSON"):
        load_family(broken)


def test_a_newer_format_is_refused(traced, tmp_path):
    path, _ = traced
    lines = path.read_text().splitlines(keepends=True)
    header = json.loads(lines[0])
    header["format_version"] = FORMAT_VERSION + 1
    newer = tmp_path / "newer.jsonl"
    newer.write_text(json.dumps(header) + "\n" + "".join(lines[1:]))
    with pytest.raises(FileError, match="upgrade lsm_ocp"):
        load_family(newer)


def test_a_file_without_a_model_loads_with_a_warning(traced, tmp_path):
    path, _ = traced
    lines = path.read_text().splitlines(keepends=True)
    header = json.loads(lines[0])
    header["header"].pop("model")
    header["format_version"] = 1
    old = tmp_path / "old.jsonl"
    old.write_text(json.dumps(header) + "\n" + "".join(lines[1:]))
    with pytest.warns(UserWarning, match="carries no model"):
        family = load_family(old)
    assert family.system is None and len(family) > 0
    with pytest.raises(FileError, match="pass system="):
        family.mode_at(0.5)


def test_a_changed_model_is_detected_by_its_fingerprint(traced, tmp_path):
    path, _ = traced
    lines = path.read_text().splitlines(keepends=True)
    header = json.loads(lines[0])
    other = lsm_ocp.library.get("double-pendulum-s2").serialize()
    header["header"]["model"]["model"] = other["model"]  # the expressions, not the hash
    changed = tmp_path / "changed.jsonl"
    changed.write_text(json.dumps(header) + "\n" + "".join(lines[1:]))
    with pytest.raises(FileError, match="does not match its fingerprint"):
        load_family(changed)


def test_overwriting_modes_needs_overwrite(traced, tmp_path):
    path, family = traced
    with pytest.raises(FileError, match="refusing to overwrite"):
        family.save(path)
    with pytest.raises(FileError, match="refusing to overwrite"):
        trace_family(family.system, 1, 0.5, checkpoint=path, progress=False)
    copy = tmp_path / "copy.jsonl"
    family.save(copy)
    family.save(copy, overwrite=True)
    header_only = tmp_path / "empty.jsonl"
    header_only.write_text(path.read_text().splitlines(keepends=True)[0])
    check_writable(header_only, overwrite=False)  # no modes in it: writable
    foreign = tmp_path / "notes.txt"
    foreign.write_text("my notes\n")
    with pytest.raises(FileError, match="refusing to overwrite"):
        check_writable(foreign, overwrite=False)


def test_a_locked_checkpoint_is_refused_at_once(traced, tmp_path):
    """Another process holds the lock: a trace on the same file fails before any work,
    and the file is left as it was."""
    _, family = traced
    target = tmp_path / "held.jsonl"
    family.save(target)
    before = target.read_bytes()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom lsm_ocp.io.files import locked\n"
            f"with locked({str(target)!r}):\n    print('held', flush=True)\n    time.sleep(30)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FileError, match="is being written by process"):
            trace_family(family.system, 1, 2.0, checkpoint=target, resume=target, overwrite=True)
        with pytest.raises(FileError, match="is being written"), locked(target):
            pass
    finally:
        holder.kill()
        holder.wait()
    assert target.read_bytes() == before


def test_records_that_are_not_objects_are_named(traced, tmp_path):
    path, _ = traced
    lines = path.read_text().splitlines(keepends=True)
    listed = tmp_path / "listed.jsonl"
    listed.write_text(lines[0] + "[1, 2, 3]\n" + "".join(lines[1:]))
    with pytest.raises(FileError, match="line 2 is a list, not a record"):
        read_records(listed, "family")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        header, _ = read_records(path, "family")
    assert header["model"]["fingerprint"] == load_family(path).system.fingerprint
