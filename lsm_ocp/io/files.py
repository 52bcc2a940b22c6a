"""The file formats: self-describing, versioned JSON, written atomically.

A document (one Mode) is one JSON object {"format": "lsm_ocp", "kind": ..., "format_version":
..., "package_version": ..., "data": ...}. A record file (a Family) is JSON lines: that
object with a "header" instead of "data" on the first line, then one JSON record per line.
Whole files are written to a temporary file in the same folder and renamed over the
target, so a reader never sees half a file; a checkpoint grows by appending records, and
a record torn by a killed process (the last line) is ignored when reading (which records
complete a save is the record kind's rule: `Family.from_records`). A file that
holds modes is replaced only when asked (`overwrite`), and one process at a time writes
a checkpoint (`locked`: an exclusive `flock` on a companion ".NAME.lock" file).

Files of format version 2 carry the model they were computed with (the serialized
`MechanicalSystem`); `stored_system` reads it back and checks a system given by the user
against it. Version 1 files (no model) still load, with a warning.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import tempfile
import warnings
from pathlib import Path

from .. import __version__
from ..errors import FileError
from ..model.system import MechanicalSystem

__all__ = [
    "FORMAT_VERSION",
    "another_run",
    "append_records",
    "check_input",
    "check_output",
    "check_writable",
    "from_json",
    "locked",
    "package_version",
    "parse_record",
    "read_document",
    "read_records",
    "stored_system",
    "to_json",
    "write_atomically",
    "write_document",
    "write_records",
]

FORMAT_VERSION = 2  # 2: the model travels with the file


def package_version() -> str:
    """The version of the running lsm_ocp code (installed or not)."""
    return __version__


def _finite(value):
    """JSON has no NaN/inf: store them as strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _restore(value):
    if isinstance(value, str) and value in ("nan", "inf", "-inf"):
        return float(value)
    if isinstance(value, dict):
        return {k: _restore(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_restore(v) for v in value]
    return value


def to_json(value) -> str:
    """JSON text of `value` with NaN and inf stored as strings (JSON has neither)."""
    return json.dumps(_finite(value), allow_nan=False)


def from_json(text: str):
    """The value of `to_json` text, NaN and inf restored."""
    return _restore(json.loads(text))


def _identity(kind):
    return {
        "format": "lsm_ocp",
        "kind": kind,
        "format_version": FORMAT_VERSION,
        "package_version": package_version(),
    }


def _line(value) -> str:
    return to_json(value) + "\n"


def write_atomically(path, data: str | bytes) -> None:
    """Write `data` (text or bytes) to a temporary file beside `path`, then rename it
    over `path`: a reader sees the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb" if isinstance(data, bytes) else "w") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_document(path, kind: str, data: dict, overwrite: bool = False) -> None:
    """Write `data` as a document of `kind` to `path`, atomically (see `check_writable`);
    a folder there is refused (`check_output`), replaced or not."""
    check_writable(check_output(path), overwrite)
    write_atomically(path, _line({**_identity(kind), "data": data}))


def write_records(path, kind: str, header: dict, records: list, overwrite: bool = False) -> None:
    """Write a record file (header line, then one line per record), atomically (see
    `check_writable`); a folder there is refused (`check_output`), replaced or not."""
    check_writable(check_output(path), overwrite)
    lines = [_line({**_identity(kind), "header": header})]
    lines += [_line(record) for record in records]
    write_atomically(path, "".join(lines))


def append_records(path, records: list) -> None:
    """Append records to a record file, one write per call."""
    with open(path, "a") as stream:
        stream.write("".join(_line(record) for record in records))
        stream.flush()


def read_records(path, kind: str) -> tuple[dict, list]:
    """(header, records) of a record file of `kind`, each record a dict; a torn last line
    is dropped. FileError naming the file and line for anything else."""
    path = Path(path)
    lines = _text(path, kind).splitlines()
    if not lines:
        raise FileError(f"{path} is empty, not an lsm_ocp file.")
    identity = _parse(path, lines[0])
    _check_identity(path, identity, kind)
    if not isinstance(identity.get("header"), dict):
        raise FileError(f"{path} holds a single document, not records (no header line).")
    records = []
    for number, line in enumerate(lines[1:], start=2):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break  # the last record was torn by an interrupted write
            raise FileError(f"{path}: line {number} is not valid JSON.") from None
        if not isinstance(record, dict):
            raise FileError(
                f"{path}: line {number} is a {type(record).__name__}, not a record (an object)."
            )
        records.append(_restore(record))
    return _restore(identity["header"]), records


def check_input(path, expected: str, kind: str = "file") -> Path:
    """`path` as a Path, after checking that it exists and is a file (`kind` "file") or
    a folder ("folder"); FileError naming it and what was `expected` there (e.g. "an
    lsm_ocp family file") otherwise. The one check of every reader of a path."""
    path = Path(path)
    if not path.exists():
        found = "it does not exist"
    elif kind == "file" and path.is_dir():
        found = "it is a folder"
    elif kind == "folder" and not path.is_dir():
        found = "it is a file, not a folder"
    else:
        return path
    raise FileError(f"cannot read {path}: {found}; {expected} was expected there.")


def _text(path, kind: str) -> str:
    """The text of the lsm_ocp file of `kind` at `path` (`check_input` first)."""
    path = check_input(path, f"an lsm_ocp {kind} file")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise FileError(f"{path} is not an lsm_ocp file (not UTF-8 text).") from None


def _parse(path, text):
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileError(f"{path} is not an lsm_ocp file (invalid JSON: {exc}).") from None


def read_document(path, kind: str) -> dict:
    """The data of a document of `kind` at `path`; FileError if it is something else."""
    path = Path(path)
    text = _text(path, kind)
    first = text.partition("\n")[0]
    try:
        identity = json.loads(first)
    except json.JSONDecodeError:
        identity = None
    if isinstance(identity, dict) and isinstance(identity.get("header"), dict):
        _check_identity(path, identity, identity.get("kind"))  # a readable record file
        raise FileError(_record_file_read_as_document(path, identity.get("kind"), kind))
    document = _parse(path, text)
    _check_identity(path, document, kind)
    if not isinstance(document.get("data"), dict):
        raise FileError(f"{path} holds records, not a single document.")
    return _restore(document["data"])


_RECORD_READERS = {
    "family": "lsm_ocp.load_family(path); take one mode of it with family.mode_at(energy) "
    "or family.modes[i] (CLI: lsm-ocp export FILE --energy E)",
}


def _record_file_read_as_document(path, found, kind) -> str:
    """The message for a record file of kind `found` read as a document of `kind`."""
    reader = _RECORD_READERS.get(found, "the reader of that kind")
    return (
        f"{path} is a {found} file (a header line, then one record per line), not a "
        f"{kind} file (one document): read it with {reader}."
    )


def _check_identity(path, document, kind):
    if not isinstance(document, dict) or document.get("format") != "lsm_ocp":
        raise FileError(f"{path} is not an lsm_ocp file.")
    if document.get("kind") != kind:
        raise FileError(f"{path} holds a {document.get('kind')!r}, not a {kind!r}.")
    version = document.get("format_version", 0)
    if not isinstance(version, int):
        raise FileError(f"{path}: format_version {version!r} is not an integer.")
    if version > FORMAT_VERSION:
        raise FileError(
            f"{path} was written by lsm_ocp {document.get('package_version')} in format "
            f"version {version}; this lsm_ocp reads up to {FORMAT_VERSION}: upgrade lsm_ocp."
        )


def parse_record(path, what: str, build):
    """`build()` (a value made from a file's record), with a malformed record reported as
    a FileError naming the file and `what` (e.g. "record 3")."""
    try:
        return build()
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        detail = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
        raise FileError(f"{path}: {what} is malformed ({detail}).") from None


def stored_system(path, model, given: MechanicalSystem | None = None):
    """The MechanicalSystem stored in a file (`model` its serialized form, None in files
    without one). A `given` system must be the stored model (same fingerprint and
    parameter values), else FileError saying what differs; it is then returned (with its
    built solvers). Without a stored model the given system (or None) is returned, with a
    warning that the model cannot be checked."""
    if model is None:
        warnings.warn(
            f"{path} carries no model (written by an lsm_ocp before format version 2): its "
            "modes cannot be checked against a system"
            + (", the system given is trusted." if given is not None else "; pass system=..."),
            stacklevel=3,
        )
        return given
    try:
        stored = MechanicalSystem.deserialize(model)
    except ValueError as exc:
        raise FileError(f"{path}: {exc}") from None
    if given is None:
        return stored
    differences = stored.differences(given)
    if differences:
        raise FileError(
            f"{path} holds modes of {stored.name}, and the system given is not that model: "
            + "; ".join(differences)
            + ". Where you gave that system (system=..., CLI --system), leave it out to use "
            "the stored model; where the file is another run's checkpoint or branch (e.g. "
            "in the folder of `lsm-ocp branches --out`), write to another file or folder "
            "(another --out), or remove this one."
        )
    return given


def check_output(path, what: str | None = None, kind: str = "file") -> Path:
    """`path` as a Path, after checking that a file (`kind` "file"), a folder ("folder")
    or either ("any": a .zarr store, a lock) can be written there, before any work: it
    is not of the other kind, and its nearest existing ancestor is a folder this process
    may write in (the folders missing below it are created by the writer). FileError
    naming `what` (e.g. "--out") and the path otherwise. Nothing is created."""
    path = Path(path)
    name = f"{what} {path}" if what else str(path)
    if kind == "file" and path.is_dir():
        raise FileError(
            f"{name} is a folder, not a file; give the path of a file (for instance one "
            "inside this folder)."
        )
    if kind == "folder" and path.exists() and not path.is_dir():
        raise FileError(f"{name} is a file, not a folder; give a folder (new or existing).")
    ancestor = path.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise FileError(
            f"{name} cannot be written: {ancestor} is a file, not a folder, so nothing can "
            "be created under it; choose a path whose folders are folders (or do not exist yet)."
        )
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise FileError(
            f"{name} cannot be written: the folder {ancestor} is not writable by this user; "
            "choose another folder."
        )
    return path


def check_writable(path, overwrite: bool) -> None:
    """FileError unless `path` may be written (`check_output`: a file, or a folder such
    as an atlas's .zarr store) and it does not exist, is empty, is an lsm_ocp file that
    holds no modes, or `overwrite` is True."""
    path = check_output(path, kind="any")
    if overwrite or not path.exists():
        return
    if path.is_dir():
        raise FileError(
            f"{path} is an existing folder; refusing to overwrite it. A file (a family "
            "checkpoint, a mode, a design) cannot be written there: give the path of a file. "
            "An atlas (.zarr store) there is replaced with overwrite=True (CLI: --force)."
        )
    if path.stat().st_size == 0:
        return
    held = _modes_held(path)
    if held == 0:
        return
    what = "an lsm_ocp file with modes" if held is None else f"{held} modes"
    raise FileError(
        f"{path} exists and holds {what}; refusing to overwrite it. Pass overwrite=True "
        "(CLI: --force) to replace it, resume it (--resume), or choose another file."
    )


def nothing_to_resume(path) -> FileError:
    """The refusal of a resume (CLI --resume) where `path`, the run's file, does not exist:
    the same words for every command that resumes."""
    return FileError(
        f"cannot resume: {path} does not exist, so there is no run to continue. Give the "
        "file of the run to continue, or start a new run without --resume (resume=False)."
    )


def same_file(path, other) -> bool:
    """Whether `other` (a path or None) names the file `path` (a resume's file that is
    also its checkpoint)."""
    return other is not None and Path(path).resolve() == Path(other).resolve()


def another_run(path, what: str, differences: list, remedy: str) -> FileError:
    """The refusal of a resume of `path` that holds another `what` ("run", "sweep"), the
    same words for every command that resumes: each difference (name, asked, in the
    file) said "asked for NAME ASKED instead of STORED in the file", one already in words
    (a str) as it is; then `remedy`."""
    said = [
        item
        if isinstance(item, str)
        else f"asked for {item[0]} {item[1]} instead of {item[2]} in the file"
        for item in differences
    ]
    return FileError(f"cannot resume {path}: it is another {what} ({'; '.join(said)}). {remedy}")


def check_replaceable(path, overwrite: bool) -> None:
    """FileError if `path` (an output that is never appended to or merged: a trajectory,
    an animation) exists and `overwrite` is False, or cannot be written (`check_output`)."""
    path = check_output(path)
    if path.exists() and not overwrite:
        raise FileError(
            f"{path} exists; refusing to overwrite it. Pass overwrite=True (CLI: --force) "
            "to replace it, or choose another file."
        )


def _modes_held(path) -> int | None:
    """How many mode records a file holds (None: not countable, e.g. not lsm_ocp)."""
    try:
        lines = _text(path, "output").splitlines()
        identity = json.loads(lines[0]) if lines else None
    except (FileError, json.JSONDecodeError, OSError):
        return None
    if not isinstance(identity, dict) or identity.get("format") != "lsm_ocp":
        return None
    if "data" in identity:
        return 1
    return sum('"mode"' in line[:12] for line in lines[1:])


_HELD = set()  # lock files this process holds (a second flock in one process would block)


@contextlib.contextmanager
def locked(path):
    """Hold an exclusive lock on writing `path` (POSIX `flock` on ".NAME.lock" beside it)
    for the duration of the block; FileError at once if another process holds it.
    Re-entrant within one process. FileError first if `path` cannot be written
    (`check_output`)."""
    path = check_output(path, kind="any")
    path.parent.mkdir(parents=True, exist_ok=True)
    lock_path = (path.parent / f".{path.name}.lock").resolve()
    if lock_path in _HELD:
        yield
        return
    with open(lock_path, "a+") as stream:
        try:
            fcntl.flock(stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            stream.seek(0)
            holder = stream.read().strip() or "another process"
            raise FileError(
                f"{path} is being written by {holder}; wait for it to finish (or stop it), "
                "or write to another file. Two runs on one file would mix their modes."
            ) from None
        stream.seek(0)
        stream.truncate()
        stream.write(f"process {os.getpid()}")
        stream.flush()
        _HELD.add(lock_path)
        try:
            yield
        finally:
            _HELD.discard(lock_path)
            fcntl.flock(stream.fileno(), fcntl.LOCK_UN)
