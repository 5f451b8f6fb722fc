"""Helpers shared by the subcommands: JSON output, key/value tables, shared options."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping
from pathlib import Path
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
        return "" if math.isnan(value) else f"{value:.6g}"  # NaN: nothing to report
    return str(value)


def print_table(rows: Mapping[str, Any], title: str | None = None) -> None:
    """Aligned `key  value` lines for the human-readable output of a subcommand."""
    if title:
        print(title)
    width = max((len(k) for k in rows), default=0)
    for key, value in rows.items():
        print(f"  {key:<{width}}  {format_value(value)}")


def emit(report: Mapping[str, Any], as_json: bool, title: str) -> None:
    """A subcommand's result: one JSON object, or an aligned table under a title."""
    if as_json:
        print_json(report)
    else:
        print_table(report, title=title)


def add_vdd_argument(parser: Any, default: str | None = "0.70") -> None:
    """--vdd outside a device's options (chip and policy show, flight), with the device's
    help (`DeviceSpec.vdd_rel`): multiples of Vmin, volts with a V suffix, or 'nominal'."""
    from berry_edge.accelerator.spec import DEVICE_FIELDS

    shown = f" (default: {default})" if default else ""
    parser.add_argument("--vdd", default=default,
                        help=DEVICE_FIELDS["vdd_rel"].metadata["help"] + shown)


def add_group(sub: Any, name: str, help: str) -> Any:
    """A subcommand with its own subcommands (`chip list|show`, `policy show`, ...)."""
    parser = sub.add_parser(name, help=help)
    return parser.add_subparsers(dest=f"{name}_command", required=True,
                                 parser_class=type(parser))


def command_line(argv: list[str], *extra: str) -> str:
    """The `berry-edge ...` command a user typed (plus `extra` arguments), quoted for a
    shell: what an interrupted command prints to continue."""
    import shlex

    return "berry-edge " + shlex.join([*argv, *extra])


def stop_exit_code() -> int:
    """128 + the signal that stopped the run (130: Ctrl-C, 143: SIGTERM)."""
    import signal

    from berry_edge.interrupts import requested

    return 128 + (requested() or signal.SIGINT)


MAX_WORKERS = 1024
"""More worker processes than any machine here runs (and than a pipe's semaphore holds)."""


def worker_count(text: str) -> int:
    """argparse type of --workers: a whole number from 1 to MAX_WORKERS (a usage error, exit
    2, otherwise)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if not 1 <= value <= MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"must be from 1 to {MAX_WORKERS}, got {value}")
    return value


def output_text(text: str) -> str:
    """argparse type of a learn or train --out: a path, not an empty one (which would mean
    the current directory or, silently, the default)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path names no directory: give a path")
    return text


def output_path(text: str) -> Path:
    """argparse type of the --out of evaluate, sweep and reproduce (`output_text`)."""
    return Path(output_text(text))


def warn_if_no_updates(steps: int, learning_starts: int, command: str) -> bool:
    """A run whose steps end before learning starts takes no update: say so on stderr,
    naming the options of `command` that change it (learn before it starts, train when it
    has finished, its input checked). Returns whether it warned."""
    import sys

    if steps <= learning_starts:
        print(f"berry-edge: warning: --steps {steps} ends before learning starts (after "
              f"learning_starts = {learning_starts} env steps): the run takes no update and "
              f"its policy stays as it started; give {command} more --steps or a lower "
              f"--set learning_starts=N", file=sys.stderr)
        return True
    return False
