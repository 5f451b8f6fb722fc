"""Run directories (created fresh, never overwritten without --force, checked writable), the
lifecycle of a learn or train run's directory (`RunDir`: its config record, checkpoint,
metrics, resume check and interruption) and atomic writes (a reader never sees half a file;
a crash leaves the old one in place)."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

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


def write_bytes_atomic(path: Path, content: bytes) -> None:
    """`path.write_bytes(content)`, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(content)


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


CONFIG_FILE = "config.json"
RUN_FILE = "run.json"
"""What made a run directory: the command and its config with the config's digest, written
next to config.json when the run starts; resume checks config.json against it."""


def config_digest(config: Mapping[str, Any]) -> str:
    """The SHA-256 of a config's canonical JSON (sorted keys, no spaces)."""
    blob = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def record_run(out_dir: Path, command: str, config: Mapping[str, Any]) -> None:
    """Writes a new run's config.json (indented JSON) and then its run.json (`command`, the
    config and its digest), each atomically."""
    write_text_atomic(out_dir / CONFIG_FILE, json.dumps(dict(config), indent=2) + "\n")
    record = {"command": command, "config_sha256": config_digest(config),
              "config": dict(config)}
    write_text_atomic(out_dir / RUN_FILE, json.dumps(record, indent=2) + "\n")


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text())


def made_by(out_dir: Path) -> str | None:
    """The command recorded in a run directory's run.json (None: none is recorded, as in
    directories made before run.json existed)."""
    try:
        record = _read_json(out_dir / RUN_FILE)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise BerryError(f"{out_dir / RUN_FILE}: not a readable run record ({exc})") from None
    command = record.get("command") if isinstance(record, dict) else None
    if not isinstance(command, str):
        raise BerryError(f"{out_dir / RUN_FILE}: not a run record (no command)")
    return command


def first_difference(started: Mapping[str, Any], now: Mapping[str, Any]) -> str:
    """The first field (in the started config's order) where `now` differs from `started`,
    said as "die is 5, the run was started with 0" (or "... is missing", "... was added"),
    with the number of further fields that differ."""
    said = []
    for key, value in started.items():
        if key not in now:
            said.append(f"{key} is missing (the run was started with {value!r})")
        elif json.dumps(now[key]) != json.dumps(value):
            said.append(f"{key} is {now[key]!r}, the run was started with {value!r}")
    said += [f"{key} was added (the run was started without it)"
             for key in now if key not in started]
    if not said:
        return "its fields are reordered or reformatted"
    more = len(said) - 1
    return said[0] + (f" (and {more} more field{'s' * (more > 1)})" if more else "")


STATE_FILE = "state.npz"
"""A run's resumable checkpoint, written atomically between steps and on Ctrl-C / SIGTERM."""
METRICS_FILE = "metrics.csv"
"""A run's rows, one per episode; a resumed run keeps those its checkpoint covers."""


class Interrupted(Exception):
    """Ctrl-C or SIGTERM stopped a run after it saved its checkpoint: `run_dir` resumes
    from it (the CLI says how, and exits with 128 + the signal)."""

    def __init__(self, run_dir: Path) -> None:
        super().__init__(str(run_dir))
        self.run_dir = run_dir


@dataclass(frozen=True)
class RunKind:
    """A kind of run directory: the `command` that makes it, how its errors name it
    (`what`: "learning" says "learning run" and "learning checkpoint"), its config type
    (`to_dict` / `from_dict`, the config.json it records) and, for a directory made
    before run.json existed, which command a config.json's keys belong to
    (`guess_command`)."""

    command: str
    what: str
    config: Any
    guess_command: Callable[[Mapping[str, Any]], str | None] | None = None


@dataclass(frozen=True)
class RunDir:
    """The directory of one run of `kind` and its lifecycle: `start` records a new run's
    config (config.json, run.json) and its metrics header; `resume` reopens an interrupted
    one, only with the config it was started with and only from a checkpoint; between
    steps the run saves its checkpoint (`save_checkpoint`), and a stop requested then is
    `interrupted`. The directory itself is made by `prepare_run_dir` (never overwritten
    without --force)."""

    path: Path
    kind: RunKind

    @property
    def state_file(self) -> Path:
        return self.path / STATE_FILE

    def start(self, config: Any, tables: Mapping[str, Sequence[str]]) -> None:
        """A new run: its config recorded (`record_run`) and the CSV files it appends rows
        to (`tables`: their names and fields) with their header."""
        record_run(self.path, self.kind.command, config.to_dict())
        for name, fields in tables.items():
            with (self.path / name).open("w", newline="") as fh:
                csv.DictWriter(fh, fields).writeheader()

    def append(self, name: str, fields: Sequence[str]) -> tuple[TextIO, csv.DictWriter]:
        """The CSV file `name` opened to append rows of `fields` (close the file)."""
        fh = (self.path / name).open("a", newline="")
        return fh, csv.DictWriter(fh, fields)

    def config(self) -> Any:
        """The config the run was started with (its verified config.json,
        `recorded_config`)."""
        return self.kind.config.from_dict(self.recorded_config())

    def recorded_config(self) -> dict[str, Any]:
        """The run's config.json once verified: a directory another command made is
        refused in one line naming that command (from run.json, else the kind's
        `guess_command` of config.json's keys), and a config.json that differs from the
        config run.json recorded (edited, emptied) in one line naming the first differing
        field. A directory without run.json (made before it existed) is taken as its
        config.json says."""
        out_dir, command, what = self.path, self.kind.command, f"{self.kind.what} run"
        try:
            config = _read_json(out_dir / CONFIG_FILE)
            if not isinstance(config, dict):
                raise ValueError(f"{CONFIG_FILE} holds no JSON object")
        except (OSError, ValueError) as exc:
            raise BerryError(f"{out_dir}: not a {what} directory ({exc})") from None
        maker = made_by(out_dir)
        if maker is None and self.kind.guess_command is not None:
            maker = self.kind.guess_command(config)
        if maker is not None and maker != command:
            raise BerryError(f"{out_dir} was made by `berry-edge {maker}`, not `berry-edge "
                             f"{command}`: continue it with: berry-edge {maker} --resume "
                             f"{out_dir}")
        if (out_dir / RUN_FILE).is_file():
            record = _read_json(out_dir / RUN_FILE)
            started = record.get("config")
            if not isinstance(started, dict) or config_digest(started) != record.get(
                    "config_sha256"):
                raise BerryError(f"{out_dir / RUN_FILE}: damaged (its config does not match "
                                 "its digest)")
            if config_digest(config) != record["config_sha256"]:
                field = first_difference(started, config)
                raise BerryError(f"{out_dir / CONFIG_FILE} was edited after the run started: "
                                 f"{field}; resume needs the config the run was started with "
                                 f"(kept in {out_dir / RUN_FILE})")
        return config

    def check_resumable(self, config: Any, checkpoint: bool = True) -> None:
        """The run continues only with the config it was started with (`config` against
        the recorded one, as config.json records both: one line naming the first field
        that differs) and, with `checkpoint`, from its checkpoint."""
        saved, given = self.config().to_dict(), config.to_dict()
        field = next((k for k, v in given.items() if saved.get(k) != v), None)
        if field is not None:
            raise BerryError(f"{self.path} was started with {field}={saved.get(field)!r}, not "
                             f"{given[field]!r}: resume it with the config in its "
                             f"{CONFIG_FILE}")
        if checkpoint and not self.state_file.is_file():
            raise BerryError(f"{self.path} has no checkpoint yet: start it again with --force")

    def resume(self, config: Any) -> dict[str, Any]:
        """Reopens an interrupted run (`check_resumable`), clears what a killed process
        left half-written, and returns its checkpoint's arrays."""
        self.check_resumable(config)
        remove_stale_temporaries(self.path)
        return load_arrays(self.state_file, f"{self.kind.what} checkpoint")

    def restored(self, restore: Callable[[], Any]) -> Any:
        """`restore()` (reading the checkpoint into the run), its failure on a checkpoint
        of another run said in one line."""
        try:
            return restore()
        except (KeyError, ValueError, TypeError, BerryError) as exc:
            raise BerryError(f"{self.state_file}: not a checkpoint of this run "
                             f"({exc})") from None

    def keep_rows(self, name: str, rows: int) -> None:
        """Cuts the CSV file `name` back to the rows the checkpoint covers."""
        keep_first_rows(self.path / name, rows)

    def save_checkpoint(self, arrays: dict[str, Any]) -> None:
        """The resumable checkpoint, written atomically (`save_arrays`)."""
        save_arrays(self.state_file, arrays)

    def last_checkpoint(self) -> dict[str, Any] | None:
        """The checkpoint's arrays, or None if there is no readable one (what an interrupted
        command reports)."""
        try:
            return load_arrays(self.state_file, f"{self.kind.what} checkpoint")
        except BerryError:
            return None

    def interrupted(self) -> Interrupted:
        """What a run raises when a stop was requested and its checkpoint is saved."""
        return Interrupted(self.path)


def claim_dir(path: str | Path, command: str, settings: Mapping[str, Any], force: bool,
              guess: Callable[[Path], tuple[str, Mapping[str, Any] | None] | None],
              keep_on_force: Sequence[str] = (), differs: str = "other settings") -> Path:
    """The output directory of a command that continues into an existing one (sweep,
    reproduce), marked with run.json (`command` and its `settings`): a new or empty
    directory is created and marked; one made by `command` with the same settings is
    continued; one another command made (run.json, else `guess` of its files: the command
    and, if known, the settings; None: not a berry-edge directory) or one of `command` with
    other settings is refused in one line with nothing written, unless `force`: then a
    directory of another command is emptied, and one of other settings keeps only the
    entries named in `keep_on_force`. `differs` names what the settings are in the message."""
    out = check_output_location(path)
    if out.is_dir() and any(out.iterdir()):
        maker = made_by(out)
        recorded: Mapping[str, Any] | None = None
        if maker is not None:
            record = _read_json(out / RUN_FILE)
            recorded = record.get("config") if isinstance(record, dict) else None
        else:
            guessed = guess(out)
            maker, recorded = guessed if guessed is not None else (None, None)
        if maker != command:
            made = (f"was made by `berry-edge {maker}`, not" if maker is not None
                    else "is not empty and was not made by")
            if not force:
                raise BerryError(f"{out} {made} `berry-edge {command}`: give another --out "
                                 "(or --force to replace it)")
            prepare_run_dir(out, force=True)
        elif recorded is not None and dict(recorded) != dict(settings):
            if not force:
                field = first_difference(recorded, settings).replace(
                    "the run was started with", "the directory holds")
                raise BerryError(f"{out} holds a `berry-edge {command}` run of {differs}: "
                                 f"{field}; give another --out, the same {differs}, or "
                                 "--force to rewrite it")
            for entry in out.iterdir():
                if entry.name not in keep_on_force:
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    else:
        prepare_run_dir(out)
    record = {"command": command, "config_sha256": config_digest(settings),
              "config": dict(settings)}
    write_text_atomic(out / RUN_FILE, json.dumps(record, indent=2) + "\n")
    return out


def guess_maker(out: Path, tasks_mean: str,
                command_of: Callable[[Mapping[str, Any]], str | None]
                ) -> tuple[str, Mapping[str, Any] | None] | None:
    """The command that made a directory without run.json (made before run.json existed),
    from its files: config.json a learn or train run (`command_of` its keys), invocations.csv
    a reproduce run, a summary.csv or table.md a sweep (its grid unknown), a task store alone
    `tasks_mean`; None: none of these."""
    if (out / CONFIG_FILE).is_file():
        try:
            config = _read_json(out / CONFIG_FILE)
        except (OSError, ValueError):
            config = None
        command = command_of(config) if isinstance(config, dict) else None
        return command or "learn or train", None
    if (out / "invocations.csv").is_file():
        return "reproduce", None
    if any((out / name).is_file() for name in ("summary.csv", "table.md")):
        return "sweep", None
    if (out / "tasks").is_dir():
        return tasks_mean, None
    return None
