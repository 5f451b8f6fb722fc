"""The `berry-edge` command: a thin shell over library calls.

All argparse code lives in this package, one module per area, each with a
`register(subparsers)` function; every subcommand parses its arguments and makes one library
call that a user could also make from Python. A `BerryError` (bad input) becomes one line on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from berry_edge import __version__
from berry_edge.cli import chip, evaluate, learn, nav, policy, reproduce, train
from berry_edge.cli.util import command_line
from berry_edge.errors import BerryError, ClusterError
from berry_edge.interrupts import Stopped, handle_signals

AREAS = [chip, policy, nav, train, learn, evaluate, reproduce]
"""In the order `berry-edge --help` lists their subcommands."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"berry-edge: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="berry-edge", description="Emulated on-device reinforcement learning "
                     "on an undervolted accelerator (BERRY, DAC 2023). Voltages are in "
                     "multiples of Vmin = 0.70 V unless suffixed with V.")
    parser.add_argument("--version", action="version", version=f"berry-edge {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for area in AREAS:
        area.register(sub)
    return parser


def one_line(message: str) -> str:
    """A message with its unprintable characters (a newline, a control character in a name
    the user typed) escaped, so that it stays one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)


def main(argv: list[str] | None = None) -> int:
    """Runs one subcommand. Bad input: one line, exit 2; a failing file system (a read-only
    output, a full disk): one line, exit 2 too (a checkpoint that cannot be written: the
    previous one intact). The first
    Ctrl-C or SIGTERM stops it (the long commands say what they saved and how to continue):
    exit 130 or 143."""
    exiting = argv is None  # the program itself, not a call from Python
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        with handle_signals(exiting=exiting):
            return int(args.func(args) or 0)
    except ClusterError as exc:
        print(f"berry-edge: error: {one_line(str(exc))}\n"
              f"continue with: {exc.resume or command_line(argv)}", file=sys.stderr)
        return 2
    except BerryError as exc:
        print(f"berry-edge: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine's side (a full disk, a file-size limit, ...)
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"berry-edge: error: {one_line(f'{exc.strerror or exc}{where}')}",
              file=sys.stderr)
        return 2
    except MemoryError:  # the last guard: a size or count given that nothing caught before
        print(f"berry-edge: error: out of memory for `{' '.join(argv)}` (is a size or count "
              "too large?)", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # the commands that keep nothing of a partial run
        signal = f" ({exc})" if isinstance(exc, Stopped) else ""
        print(f"berry-edge: interrupted{signal}; {args.command} keeps nothing of an unfinished "
              f"run\nstart again with: {command_line(argv)}", file=sys.stderr)
        return exc.exit_code if isinstance(exc, Stopped) else 130
