"""Reading TOML spec files (design, sweep): typed values, paths relative to the spec,
the [output] table; every error is a FileError naming the spec file and the key.

Values are typed by *kinds* (`lsm_ocp.checks.check_kind`); a schema maps each key a
table may have to its kind.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from ..checks import check_kind
from ..errors import FileError
from ..model import library
from .files import check_input

__all__ = ["read_spec", "spec_entries", "spec_outputs", "spec_system", "spec_table", "spec_value"]

_PARAMETER = (float, [float])  # a parameter's value: a number or a list of numbers


def _shown(key: str, kind) -> str:
    """How a message names `key`: "[key]" for a table, "[[key]]" for a list of tables."""
    return f"[{key}]" if kind is dict else f"[[{key}]]" if kind == [dict] else key


def spec_value(path, table: dict, key: str, kind, where: str = ""):
    """table[key] as `kind` (its numbers as floats where the kind is float); FileError
    naming the spec file and the key (after `where`, e.g. "[output] ") otherwise."""
    try:
        return check_kind(f"{where}{_shown(key, kind)}", table[key], kind)
    except TypeError as error:
        raise FileError(f"{path}: {error} Correct it in the spec.") from None


def spec_table(path, table: dict, schema: dict, where: str = "", required=()) -> dict:
    """The entries of `table` typed by `schema` (key -> kind); FileError naming the
    spec file and `where` (the table, e.g. "[mesh]"; "" for the spec itself) for a key
    outside the schema, a missing or empty `required` key (a tuple of keys, or a dict
    key -> how to name it) or a value of the wrong kind."""
    name = where or "the spec"
    unknown = sorted(set(table) - set(schema))
    if unknown:
        takes = ", ".join(_shown(key, kind) for key, kind in schema.items())
        raise FileError(
            f"{path}: {name} has keys {sorted(table)}; unknown field(s) {unknown}: {name} "
            f"takes {takes}."
        )
    if not isinstance(required, dict):
        required = {key: _shown(key, schema[key]) for key in required}
    missing = [required[k] for k in required if k not in table]
    empty = [required[k] for k in required if k in table and table[k] in ("", [], {})]
    if missing or empty:
        *first, last = required.values()
        needs = f"{', '.join(first)} and {last}" if first else last
        lacks = [
            f"{', '.join(keys)} {'is' if len(keys) == 1 else 'are'} {state}"
            for keys, state in ((missing, "missing"), (empty, "empty"))
            if keys
        ]
        raise FileError(f"{path}: {name} needs {needs}; {' and '.join(lacks)}.")
    prefix = f"{where} " if where else ""
    return {key: spec_value(path, table, key, schema[key], prefix) for key in table}


def spec_entries(path, table: dict, kind, where: str) -> dict:
    """A table of free keys (parameter names, grid labels) whose every value is `kind`."""
    return {key: spec_value(path, table, key, kind, f"{where} ") for key in table}


def read_spec(path, schema: dict, required) -> dict:
    """The TOML table of a spec file typed by `schema` (`spec_table`); FileError unless
    it parses and has every `required` key."""
    path = check_input(path, "a TOML spec file")
    try:
        spec = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise FileError(f"{path} is not valid TOML: {error}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise FileError(f"cannot read the spec {path}: {error}") from None
    return spec_table(path, spec, schema, "", required)


def spec_system(path: Path, spec: dict):
    """The spec's `system` (a built-in name, or "file.py:function" relative to the spec's
    folder) with its [nominal] parameter values (each a number or a list of numbers)."""
    text = spec["system"]
    if ":" in text and text not in library.names():
        file, _, function = text.rpartition(":")
        text = f"{(path.parent / file) if not Path(file).is_absolute() else file}:{function}"
    try:
        system = library.load(text)
    except ValueError as error:
        raise FileError(f"{path}: system = {spec['system']!r}: {error}") from None
    if spec.get("nominal"):
        values = spec_entries(path, spec["nominal"], _PARAMETER, "[nominal]")
        try:
            system = system.with_params(**values)
        except ValueError as error:
            raise FileError(f"{path}: [nominal]: {error}") from None
    return system


def spec_outputs(path: Path, spec: dict, defaults: dict) -> dict:
    """{"figure": Path or None, "file": Path or None} from the spec's [output], relative
    to the spec's folder; `defaults` gives each a suffix for the spec's own name, or None."""
    output = spec_table(path, spec.get("output", {}), {"figure": str, "file": str}, "[output]")
    found = {}
    for key, suffix in defaults.items():
        if key in output:
            found[key] = path.parent / output[key]
        else:
            found[key] = None if suffix is None else path.parent / f"{path.stem}{suffix}"
    return found
