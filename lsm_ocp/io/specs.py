"""Reading TOML spec files (design, sweep): typed values, paths relative to the spec,
the [output] table; every error names the spec file and the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

from ..model import library

__all__ = ["read_spec", "spec_outputs", "spec_system", "spec_value"]


def read_spec(path, kind: str, required: dict, optional: dict) -> dict:
    """The TOML table of a `kind` spec file; ValueError unless it parses, has every key of
    `required` (non-empty) and no key outside `required` and `optional` (both map a key
    to how the message names it, e.g. "targets" -> "[[targets]]")."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path} is not valid TOML: {error}") from None
    unknown = set(spec) - set(required) - set(optional)
    if unknown or not all(spec.get(key) for key in required):
        *first, last = required.values()
        needs = f"{', '.join(first)} and {last}" if first else last
        raise ValueError(
            f"{path}: a {kind} spec needs {needs} (and may have "
            f"{', '.join(optional.values())}); unknown keys: {sorted(unknown) or 'none'}."
        )
    return spec


def spec_value(path, table: dict, key: str, kind, where: str = ""):
    """table[key], ValueError naming the spec file and key if it is not of `kind`."""
    value = table[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ValueError(
            f"{path}: {where}{key} must be a {names}, got {value!r} ({type(value).__name__})."
        )
    return value


def spec_system(path: Path, spec: dict):
    """The spec's `system` (a built-in name, or "file.py:function" relative to the spec's
    folder) with its [nominal] parameter values."""
    text = spec_value(path, spec, "system", str)
    if ":" in text and text not in library.names():
        file, _, function = text.rpartition(":")
        text = f"{(path.parent / file) if not Path(file).is_absolute() else file}:{function}"
    system = library.load(text)
    if spec.get("nominal"):
        system = system.with_params(**spec_value(path, spec, "nominal", dict))
    return system


def spec_outputs(path: Path, spec: dict, defaults: dict) -> dict:
    """{"figure": Path or None, "file": Path or None} from the spec's [output], relative
    to the spec's folder; `defaults` gives each a suffix for the spec's own name, or None."""
    output = spec_value(path, spec, "output", dict) if "output" in spec else {}
    unknown = set(output) - {"figure", "file"}
    if unknown:
        raise ValueError(f"{path}: [output] takes figure and file, not {sorted(unknown)}.")
    found = {}
    for key, suffix in defaults.items():
        if key in output:
            found[key] = path.parent / spec_value(path, output, key, str, "[output] ")
        else:
            found[key] = None if suffix is None else path.parent / f"{path.stem}{suffix}"
    return found
