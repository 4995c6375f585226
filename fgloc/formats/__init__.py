"""Readers and writers for the file formats of SPEC.md, one module per format family.

Every reader raises :class:`FormatError` with a message that names the file and the field or row.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


class FormatError(ValueError):
    """A file does not follow SPEC.md; the message names the file and the field or row."""

    def __init__(self, path: str | Path, what: str):
        self.path = Path(path)
        self.what = what
        super().__init__(f"{path}: {what}")


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping, turning every failure into a FormatError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "file does not exist")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise FormatError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise FormatError(path, "expected a YAML mapping at the top level")
    return data


def load_json(path: str | Path, what: str) -> Any:
    """Read a JSON file named by a map field (``what``), turning every failure into a FormatError."""
    import json
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, f"{what} does not exist")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(path, f"not valid JSON ({e})") from None


def require(data: dict, key: str, path: str | Path, kind: type | tuple = object):
    """``data[key]``, or a FormatError naming the missing or mistyped field."""
    if key not in data or data[key] is None:
        raise FormatError(path, f"missing required field '{key}'")
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind in (int, float, (int, float)):
        raise FormatError(path, f"field '{key}' should be {_kind_name(kind)}, got {value!r}")
    return value


def number_list(data: dict, key: str, path: str | Path, length: int | tuple[int, ...] | None = None,
                required: bool = True) -> list[float] | None:
    """A list of numbers under ``key``, checked for length; None where absent and not required."""
    if not required and data.get(key) is None:
        return None
    value = require(data, key, path, list)
    try:
        out = [float(v) for v in value]
        if any(isinstance(v, bool) for v in value):
            raise TypeError
    except (TypeError, ValueError):
        raise FormatError(path, f"field '{key}' should be a list of numbers, got {value!r}") from None
    lengths = (length,) if isinstance(length, int) else length
    if lengths is not None and len(out) not in lengths:
        want = " or ".join(str(n) for n in lengths)
        raise FormatError(path, f"field '{key}' should have {want} numbers, got {len(out)}")
    return out


def _kind_name(kind) -> str:
    names = {str: "a string", int: "an integer", float: "a number", list: "a list", dict: "a mapping"}
    if isinstance(kind, tuple):
        return " or ".join(names.get(k, k.__name__) for k in kind)
    return names.get(kind, kind.__name__)
