"""Reading the project's YAML data files (`chips/*.yaml`, `sim/worlds/*.yaml`, `sim/uavs/*.yaml`).

Every problem (unreadable file, malformed YAML, unknown key, wrong type, missing field, value
out of range) is a `BerryError` that names the file and the dotted field.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml

from berry_edge.errors import BerryError
from berry_edge.filecache import cached_load


def read_yaml(path: Path) -> Any:
    """`yaml.safe_load` of a file, with read and syntax errors as one-line `BerryError`s.

    Parsed once per file version and process (`berry_edge.filecache`: evaluation tasks
    build their world and airframe per fault map); each call returns its own copy."""
    try:
        return copy.deepcopy(cached_load(_parse_yaml, path))
    except (OSError, UnicodeDecodeError) as exc:
        raise BerryError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise BerryError(f"{path}: malformed YAML{where}") from None


def _parse_yaml(path: Path) -> Any:
    return yaml.load(path.read_text(), Loader=_LOADER)


_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""libyaml's safe loader where PyYAML was built with it (the same documents, 10x faster)."""


class Section:
    """Typed, validated access to one mapping of a file; rejects keys it was not told about."""

    def __init__(self, path: Path, data: Any, where: str, allowed: set[str]):
        self.path, self.where = path, where
        if not isinstance(data, dict):
            self.fail(where or "top level", "must be a mapping")
        unknown = sorted(str(k) for k in set(data) - allowed)
        if unknown:
            self.fail(self._name(unknown[0]), "unknown key")
        self.data: dict[str, Any] = data

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, field: str, problem: str) -> None:
        raise BerryError(f"{self.path}: field '{field}': {problem}")

    def section(self, key: str, allowed: set[str]) -> Section:
        if key not in self.data:
            self.fail(self._name(key), "missing")
        return Section(self.path, self.data[key], self._name(key), allowed)

    def text(self, key: str, default: str | None = None) -> str:
        value = self.data.get(key, default)
        if value is None:
            self.fail(self._name(key), "missing")
        if not isinstance(value, str):
            self.fail(self._name(key), f"must be a string, got {type(value).__name__}")
        return value

    def choice(self, key: str, options: tuple[str, ...], default: str | None = None) -> str:
        value = self.text(key, default)
        if value not in options:
            self.fail(self._name(key), f"must be one of {', '.join(options)}, got '{value}'")
        return value

    def flag(self, key: str) -> bool:
        value = self.data.get(key)
        if not isinstance(value, bool):
            self.fail(self._name(key), "must be true or false" if key in self.data else "missing")
        return value

    def optional_text(self, key: str) -> str | None:
        return None if self.data.get(key) is None else self.text(key)

    def number(self, key: str, lo: float = -math.inf, hi: float = math.inf,
               positive: bool = False, default: float | None = None) -> float:
        if key not in self.data:
            if default is not None:
                return default
            self.fail(self._name(key), "missing")
        return self._check(self._name(key), self.data[key], lo, hi, positive)

    def numbers(self, key: str, lo: float = -math.inf, hi: float = math.inf,
                min_length: int = 1) -> list[float]:
        """A list of at least `min_length` numbers, each in [lo, hi]."""
        value = self.data.get(key)
        if not isinstance(value, list) or len(value) < min_length:
            self.fail(self._name(key), f"must be a list of at least {min_length} numbers"
                      if key in self.data else "missing")
        return [self._check(self._name(key), v, lo, hi, False) for v in value]

    def integer(self, key: str, lo: int = 0) -> int:
        value = self.data.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(self._name(key), "must be an integer" if key in self.data else "missing")
        if value < lo:
            self.fail(self._name(key), f"must be >= {lo}, got {value}")
        return value

    def interval(self, key: str, lo: float = -math.inf, hi: float = math.inf,
                 default: tuple[float, float] | None = None) -> tuple[float, float]:
        """A `[low, high]` pair with lo <= low <= high <= hi."""
        if key not in self.data and default is not None:
            return default
        value = self.data.get(key)
        if not isinstance(value, list) or len(value) != 2:
            self.fail(self._name(key), "must be a [low, high] pair" if key in self.data
                      else "missing")
        low, high = (self._check(self._name(key), v, lo, hi, False) for v in value)
        if low > high:
            self.fail(self._name(key), f"low {low:g} is above high {high:g}")
        return low, high

    def _check(self, name: str, value: Any, lo: float, hi: float, positive: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(name, f"must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value) or value < lo or value > hi or (positive and value <= 0):
            bound = "> 0" if positive else f"in [{lo:g}, {hi:g}]"
            self.fail(name, f"must be {bound}, got {value:g}")
        return value
