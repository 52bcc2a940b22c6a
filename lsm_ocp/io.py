"""The file format: one self-describing, versioned JSON document per file, written atomically.

A document is {"format": "lsm_ocp", "kind": ..., "format_version": ..., "package_version":
..., "data": ...}. Writing goes to a temporary file in the same folder, flushed and then
renamed over the target, so a reader (or an interrupted run) never sees half a file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from importlib import metadata
from pathlib import Path

__all__ = ["FORMAT_VERSION", "package_version", "read_document", "write_document"]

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


def write_document(path, kind: str, data: dict) -> None:
    """Write `data` as a document of `kind` to `path`, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    document = {
        "format": "lsm_ocp",
        "kind": kind,
        "format_version": FORMAT_VERSION,
        "package_version": package_version(),
        "data": _finite(data),
    }
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as stream:
            json.dump(document, stream, allow_nan=False)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def read_document(path, kind: str) -> dict:
    """The data of a document of `kind` at `path`; ValueError if it is something else."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not an lsm_ocp file (invalid JSON: {exc}).") from None
    if not isinstance(document, dict) or document.get("format") != "lsm_ocp":
        raise ValueError(f"{path} is not an lsm_ocp file.")
    if document.get("kind") != kind:
        raise ValueError(f"{path} holds a {document.get('kind')!r}, not a {kind!r}.")
    if document.get("format_version", 0) > FORMAT_VERSION:
        raise ValueError(
            f"{path} was written by lsm_ocp {document.get('package_version')} in format "
            f"version {document['format_version']}; this lsm_ocp reads up to {FORMAT_VERSION}."
        )
    return _restore(document["data"])
