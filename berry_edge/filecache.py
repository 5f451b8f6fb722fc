"""Parse a data file once per process and version: `cached_load(parse, path)`.

Evaluation tasks load their chip profile, policy, world and airframe once per fault map, and
parsing them cost more than flying the map. A file's version is its resolved path, size,
inode and modification time; as in git's index, a file modified less than `SETTLE_S`
seconds ago is parsed afresh every time, because a rewrite within one tick of the file
system's clock (a few milliseconds) would leave all four unchanged.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

SETTLE_S = 2.0
"""Files younger than this are not cached."""


def settled_version(path: Path) -> tuple[Path, int, int, int] | None:
    """What versions of a file are told apart by (resolved path, size, inode, modification
    time), or None for a file younger than `SETTLE_S`, whose version may yet change unseen:
    never cache anything of it."""
    stat = path.stat()
    if time.time_ns() - stat.st_mtime_ns < SETTLE_S * 1e9:
        return None
    return path.resolve(), stat.st_size, stat.st_ino, stat.st_mtime_ns


def cached_load(parse: Callable[[Path], T], path: Path) -> T:
    """`parse(path)`, from the cache when this version of the file was parsed before.

    The result is shared between callers: `parse` must return something immutable, or the
    caller copies it. Errors are never cached (the next call parses again)."""
    version = settled_version(path)
    if version is None:
        return parse(path)
    return _cached(parse, *version)


@lru_cache(maxsize=64)
def _cached(parse: Callable[[Path], Any], path: Path, size: int, inode: int,
            mtime_ns: int) -> Any:
    return parse(path)
