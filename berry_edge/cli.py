"""The `berry-edge` command: a thin shell over library calls.

Each area of the package owns its subcommands in a `commands` module with a
`register(subparsers)` function; every subcommand parses its arguments and makes one library
call that a user could also make from Python. A `BerryError` (bad input) becomes one line on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import os

# One BLAS thread: beside numba's threads a second OpenBLAS thread made the C3F2 update
# slower on the 2-core target machine (68 vs 82 ms per classical update, same run), and
# parallel evaluation uses processes for the cores. Set it before numpy loads OpenBLAS;
# an explicit OPENBLAS_NUM_THREADS in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import importlib
import sys

from berry_edge import __version__
from berry_edge.errors import BerryError

COMMAND_MODULES = [
    "berry_edge.hw.commands",
    "berry_edge.nn.commands",
    "berry_edge.nav.commands",
    "berry_edge.rl.commands",
    "berry_edge.experiments.commands",
]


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
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BerryError as exc:
        print(f"berry-edge: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("berry-edge: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
