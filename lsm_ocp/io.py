"""The file formats: self-describing, versioned JSON, written atomically.

A document (one Mode) is one JSON object {"format": "lsm_ocp", "kind": ..., "format_version":
..., "package_version": ..., "data": ...}. A record file (a Family) is JSON lines: that
object with a "header" instead of "data" on the first line, then one JSON record per line.
Whole files are written to a temporary file in the same folder and renamed over the
target, so a reader never sees half a file; a checkpoint grows by appending records, and
a record torn by a killed process (the last line) is ignored when reading.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from importlib import metadata
from pathlib import Path

__all__ = [
    "FORMAT_VERSION",
    "append_records",
    "package_version",
    "read_document",
    "read_records",
    "write_document",
    "write_records",
]

FORMAT_VERSION = 1


def package_version() -> str:
    try:
        return metadata.version("lsm_ocp")
    except metadata.PackageNotFoundError:
        return "unknown"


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


def _identity(kind):
    return {
        "format": "lsm_ocp",
        "kind": kind,
        "format_version": FORMAT_VERSION,
        "package_version": package_version(),
    }


def _line(value) -> str:
    return json.dumps(_finite(value), allow_nan=False) + "\n"


def _write_atomically(path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_document(path, kind: str, data: dict) -> None:
    """Write `data` as a document of `kind` to `path`, atomically."""
    _write_atomically(path, _line({**_identity(kind), "data": data}))


def write_records(path, kind: str, header: dict, records: list) -> None:
    """Write a record file (header line, then one line per record), atomically."""
    lines = [_line({**_identity(kind), "header": header})]
    lines += [_line(record) for record in records]
    _write_atomically(path, "".join(lines))


def append_records(path, records: list) -> None:
    """Append records to a record file, one write per call."""
    with open(path, "a") as stream:
        stream.write("".join(_line(record) for record in records))
        stream.flush()


def read_records(path, kind: str) -> tuple[dict, list]:
    """(header, records) of a record file of `kind`; a torn last line is dropped."""
    path = Path(path)
    lines = path.read_text().splitlines()
    if not lines:
        raise ValueError(f"{path} is empty, not an lsm_ocp file.")
    identity = _parse(path, lines[0])
    _check_identity(path, identity, kind)
    if "header" not in identity:
        raise ValueError(f"{path} holds a single document, not records.")
    records = []
    for number, line in enumerate(lines[1:], start=2):
        try:
            records.append(_restore(json.loads(line)))
        except json.JSONDecodeError:
            if number == len(lines):
                break  # the last record was torn by an interrupted write
            raise ValueError(f"{path}: line {number} is not valid JSON.") from None
    return _restore(identity["header"]), records


def _parse(path, text):
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not an lsm_ocp file (invalid JSON: {exc}).") from None


def read_document(path, kind: str) -> dict:
    """The data of a document of `kind` at `path`; ValueError if it is something else."""
    path = Path(path)
    document = _parse(path, path.read_text())
    _check_identity(path, document, kind)
    if "data" not in document:
        raise ValueError(f"{path} holds records, not a single document.")
    return _restore(document["data"])


def _check_identity(path, document, kind):
    if not isinstance(document, dict) or document.get("format") != "lsm_ocp":
        raise ValueError(f"{path} is not an lsm_ocp file.")
    if document.get("kind") != kind:
        raise ValueError(f"{path} holds a {document.get('kind')!r}, not a {kind!r}.")
    if document.get("format_version", 0) > FORMAT_VERSION:
        raise ValueError(
            f"{path} was written by lsm_ocp {document.get('package_version')} in format "
            f"version {document['format_version']}; this lsm_ocp reads up to {FORMAT_VERSION}."
        )
