"""Ctrl-C and SIGTERM in the long commands: the first signal stops cleanly, the second at once.

`handle_signals()` (the CLI wraps every subcommand in it) turns the first SIGINT or SIGTERM
into `Stopped`, raised where the program is: worker pools end their processes on the way out
(`berry_edge.experiments.backends`) and the command prints what was saved and how to go on.
A loop that can only stop between steps (on-device learning checkpoints between episodes)
opens `handle_signals(defer=True)` and checks `requested()` instead. A second signal leaves
at once, with exit code 128 + the signal number (130 for Ctrl-C, 143 for SIGTERM), after the
cleanups registered with `on_leave` (ending worker processes); checkpoints are written
atomically, so the last one stays intact.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Stopped(KeyboardInterrupt):
    """The first Ctrl-C or SIGTERM of a run (a KeyboardInterrupt, so no `except Exception`
    swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _State:
    signum: int | None = None
    defer: bool = False
    depth: int = 0
    cleanups: list[Callable[[], None]] = []  # noqa: RUF012 (one process-wide list)


def requested() -> int | None:
    """The signal that asked the run to stop, or None."""
    return _State.signum


def _leave_now(signum: int) -> None:
    print(f"\nberry-edge: second {signal.Signals(signum).name}: leaving now (the last "
          "checkpoint stays)", file=sys.stderr, flush=True)
    for cleanup in list(_State.cleanups):
        try:
            cleanup()
        except Exception:
            pass
    sys.stdout.flush()
    os._exit(128 + signum)


def _handler(signum: int, frame: object) -> None:
    if _State.signum is not None:
        _leave_now(signum)
    _State.signum = signum
    if not _State.defer:
        raise Stopped(signum)


@contextmanager
def handle_signals(defer: bool = False, exiting: bool = False) -> Iterator[None]:
    """SIGINT and SIGTERM handled as above inside the block; nestable. With `defer`, the
    first signal only sets `requested()`; leaving such a block with a stop requested and no
    exception under way raises `Stopped` if the block around it does not defer. `exiting`
    (the CLI, whose process ends after the block): once a stop was requested, a further
    signal leaves at once after the block too, instead of meeting Python's handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signals reach the main thread only
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    outer_defer, outer = _State.defer, _State.depth > 0
    if not outer:
        _State.signum = None
    _State.defer = defer
    _State.depth += 1
    for s in SIGNALS:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        _State.defer = outer_defer
        _State.depth -= 1
        for s, h in previous.items():
            signal.signal(s, _handler if exiting and _State.signum is not None else h)
    if _State.signum is not None and outer and not outer_defer:
        raise Stopped(_State.signum)


@contextmanager
def on_leave(cleanup: Callable[[], None]) -> Iterator[None]:
    """Runs `cleanup` if a second signal leaves while the block runs."""
    _State.cleanups.append(cleanup)
    try:
        yield
    finally:
        _State.cleanups.remove(cleanup)
