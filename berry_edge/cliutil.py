"""Small helpers shared by the subcommands: JSON output and key/value tables."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def _jsonable(value: Any) -> Any:
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def print_json(obj: Mapping[str, Any]) -> None:
    """One JSON object on stdout (numpy scalars converted, non-finite floats as null)."""
    print(json.dumps(_jsonable(obj), indent=2))


def format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def print_table(rows: Mapping[str, Any], title: str | None = None) -> None:
    """Aligned `key  value` lines for the human-readable output of a subcommand."""
    if title:
        print(title)
    width = max((len(k) for k in rows), default=0)
    for key, value in rows.items():
        print(f"  {key:<{width}}  {format_value(value)}")
