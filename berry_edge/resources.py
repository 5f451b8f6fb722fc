"""Where the bundled data (chips/, sim/, policies/) lives, installed or in a checkout."""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from berry_edge.errors import BerryError

_PACKAGE = Path(__file__).resolve().parent
_shipped = threading.local()


def data_dir(kind: str) -> Path:
    """The bundled directory `kind` ('chips', 'sim/worlds', 'sim/uavs', 'policies').

    A wheel carries the data under berry_edge/_data; a source checkout (or an editable
    install) has it at the top of the repository.
    """
    for root in (_PACKAGE / "_data", _PACKAGE.parent):
        path = root / kind
        if path.is_dir():
            return path
    raise BerryError(f"bundled data directory '{kind}' is missing from this installation")


def bundled_names(kind: str, suffix: str) -> list[str]:
    """Names of the bundled files of one kind, without their suffix, sorted."""
    return sorted(p.name[: -len(suffix)] for p in data_dir(kind).glob(f"*{suffix}"))


def resolve(kind: str, name_or_path: str | Path, suffix: str, what: str) -> Path:
    """A bundled name ('chip2') or a path to a file ('my/chip.yaml') -> an existing file.

    `what` names the thing in the error message ('chip', 'world', 'policy', ...).
    """
    text = str(name_or_path)
    local = getattr(_shipped, "files", {}).get(text)
    if local is not None:
        return local
    path = Path(text).expanduser()
    if text.endswith(suffix) or path.parent != Path("."):
        if path.is_dir():
            raise BerryError(f"{what} {text!r} is a directory, not a {suffix} file")
        if not path.is_file():
            raise BerryError(f"{what} file not found: {text!r}")
        return path
    bundled = data_dir(kind) / f"{text}{suffix}"
    if bundled.is_file():
        return bundled
    names = ", ".join(bundled_names(kind, suffix)) or "none"
    raise BerryError(f"unknown {what} {text!r} (bundled: {names}; "
                     f"or give a path to a {suffix} file)")


@contextmanager
def shipped_files(files: Mapping[str, Path]) -> Iterator[None]:
    """Inside the block, `resolve` of a text in `files` (a path as the client typed it) is
    the local copy `files[text]` of that file's content: a cluster task reads the client's
    files wherever it runs, and its rows keep the text the user gave. Per thread (a Dask
    worker runs each task in one thread); nestable."""
    before = getattr(_shipped, "files", {})
    _shipped.files = {**before, **files}
    try:
        yield
    finally:
        _shipped.files = before
