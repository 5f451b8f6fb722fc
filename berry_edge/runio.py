"""Run directories (created fresh, never overwritten without --force, checked writable) and
atomic writes (a reader never sees half a file; a crash leaves the old one in place)."""

from __future__ import annotations

import csv
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from berry_edge.errors import BerryError


def prepare_run_dir(path: str | Path, force: bool = False, resume_hint: str | None = None
                    ) -> Path:
    """An empty directory for a new run. An existing non-empty one is an error unless
    `force`, which empties it; the message offers `resume_hint` (the command that continues
    such a run) if there is one. Unwritable locations are a one-line error, and nothing is
    written before every check has passed."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise BerryError(f"output path exists and is not a directory: {out}")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            go_on = f", or continue it with: {resume_hint}" if resume_hint else ""
            raise BerryError(f"output directory {out} already exists and is not empty (use "
                             f"--force to replace it or another --out{go_on})")
        _check_writable(out)
        shutil.rmtree(out)
    parent = out.parent if not out.exists() else out
    while not parent.exists():
        parent = parent.parent
    _check_writable(parent)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BerryError(f"cannot create output directory {out}: {exc.strerror}") from None
    return out


def check_output_location(path: str | Path) -> Path:
    """A directory that may already exist (a run to continue) and can be written, checked
    without creating anything."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise BerryError(f"output path exists and is not a directory: {out}")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise BerryError(f"cannot create output directory {out}: {parent} is not a directory")
    _check_writable(parent)
    try:  # os.access says yes to root everywhere, also on a read-only file system
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        raise BerryError(f"output location {parent} is not writable: {exc.strerror}") from None
    return out


def _check_writable(path: Path) -> None:
    if not os.access(path, os.W_OK | os.X_OK):
        raise BerryError(f"output location {path} is not writable")


@contextmanager
def atomic_path(path: Path, suffix: str = "") -> Iterator[Path]:
    """A temporary sibling of `path` to write; it replaces `path` when the block succeeds
    and is removed if the block fails. `suffix` ends its name (".npz": np.savez would
    otherwise append one)."""
    tmp = path.with_name(f".{path.name}{TEMP_MARK}{os.getpid()}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:  # no space, a file-size limit, ...: the old file stays
        kept = f"; the previous {path.name} is intact" if path.exists() else ""
        raise BerryError(f"cannot write {path}: {exc.strerror or exc}{kept}") from None
    finally:
        tmp.unlink(missing_ok=True)


TEMP_MARK = ".tmp"


def remove_stale_temporaries(directory: Path) -> None:
    """Deletes the temporary files of `atomic_path` that a killed process left behind (the
    process id in their name is no longer running)."""
    for tmp in directory.glob(f".*{TEMP_MARK}*"):
        pid = tmp.name.rpartition(TEMP_MARK)[2].split(".")[0]
        if pid.isdigit() and not _running(int(pid)):
            tmp.unlink(missing_ok=True)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Dict rows (the first row's keys as the header) as CSV, written atomically."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def write_text_atomic(path: Path, text: str) -> None:
    """`path.write_text(text)`, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def save_arrays(path: Path, arrays: dict[str, Any]) -> None:
    """A resumable checkpoint (`np.savez` of `arrays`), written atomically."""
    import numpy as np

    with atomic_path(path, ".npz") as tmp:
        np.savez(tmp, **arrays)


def load_arrays(path: Path, what: str) -> dict[str, Any]:
    """Every array of a checkpoint written by `save_arrays`; unreadable: one line naming
    `what` it should have been."""
    import zipfile

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise BerryError(f"{path}: not a readable {what} ({exc})") from None


def arrays_under(arrays: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The arrays whose names start with `prefix` ("q/", "param/"), by the rest of their
    names: a checkpoint keeps each group of its arrays under one prefix."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def keep_first_rows(path: Path, rows: int) -> None:
    """Keeps the header and the first `rows` rows of a CSV file (those a checkpoint covers),
    byte for byte (the csv module ends lines with CRLF), atomically."""
    try:
        lines = path.read_bytes().splitlines(keepends=True)
    except OSError as exc:
        raise BerryError(f"{path}: cannot read the rows of the run ({exc.strerror})") from None
    if len(lines) < 1 + rows:
        raise BerryError(f"{path} has {len(lines) - 1} rows but the checkpoint covers {rows}: "
                         "the run directory is damaged")
    with atomic_path(path) as tmp:
        tmp.write_bytes(b"".join(lines[: 1 + rows]))
