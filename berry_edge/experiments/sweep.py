"""The paper's tables as grids of evaluation tasks: `berry-edge sweep robustness|chips|voltage`.

Each task is one (case, fault map) pair, seeded by that identity; its rows land in
DIR/tasks/<id>.json (atomically), so a killed sweep resumes where it stopped and any subset
re-runs bit-identically, locally or on Dask. When every task is done, the per-case summaries
are written to DIR/summary.csv; `experiments.sweep_report` renders them (DIR/table.md, the
protection plot).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from berry_edge.accelerator.spec import FAULT_FREE, DeviceSpec
from berry_edge.constants import REFERENCE_CHIP
from berry_edge.errors import BerryError
from berry_edge.experiments.backends import run_tasks
from berry_edge.experiments.evaluate import (
    MAX_MAPS,
    Case,
    check_count,
    run_task,
    summarize,
    validate_case,
)
from berry_edge.hw.chip import Chip
from berry_edge.hw.protection import NO_PROTECTION
from berry_edge.rl.config import command_of
from berry_edge.runio import atomic_path, claim_dir, guess_maker, write_csv

ROBUSTNESS_BERS = (0.0, 1e-4, 5e-4, 1e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1)
"""The paper's grid (0 to 1 %) extended to 2, 5 and 10 % (docs/training-notes.md, Bit errors)."""
PROFILED_BERS = {"chip1": (0.0016, 0.0074), "chip2": (0.00067, 0.0032)}
"""The paper's profiled-chip table: both chips at the two voltages where chip 1 shows these."""
VOLTAGE_GRID = (0.86, 0.83, 0.80, 0.77, 0.75, 0.73, 0.71, 0.70, 0.68, 0.66, 0.64)


ADDED_CASE_FIELDS = {"unsigned_activations": False, "ber_means": "bit_error_rate"}
"""Case fields added after the first sweeps: left out of task ids at these defaults."""
ADDED_PROTECTION_FIELDS = ("activation_remap",)
"""Protection options added after the first protection sweep: left out of task ids at
their defaults."""


def tasks_done(out_dir: Path) -> int:
    """Task files a sweep directory holds."""
    return len(list((out_dir / "tasks").glob("*.json")))


def task_id(case: Case, map_index: int) -> str:
    fields = case.to_dict()
    # fields added later are left out at their defaults: sweeps made before keep their ids
    for name, default in ADDED_CASE_FIELDS.items():
        if fields[name] == default:
            del fields[name]
    if not case.device.protection.any:
        del fields["protection"]
    else:  # likewise protection options added later
        defaults = asdict(NO_PROTECTION)
        for name in ADDED_PROTECTION_FIELDS:
            if fields["protection"][name] == defaults[name]:
                del fields["protection"][name]
    blob = json.dumps({"case": fields, "map": map_index}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def robustness_cases(policies: Sequence[str], base: Case) -> list[Case]:
    """Weights + activations, then weights only (left out with unsigned activation decoding,
    which changes nothing while the activations are fault-free)."""
    faulted = (True,) if base.device.unsigned_activations else (True, False)
    return [replace(base.with_device(chip=None, vdd_rel=None, activation_faults=act),
                    policy=pol, ber=p)
            for act in faulted for pol in policies for p in ROBUSTNESS_BERS]


def chip_cases(policies: Sequence[str], base: Case) -> list[Case]:
    """Both chips at the two voltages of the profiled-chip table."""
    ref = Chip.load(REFERENCE_CHIP)
    volts = [round(ref.curve.vdd_at(p), 4) for p in PROFILED_BERS[REFERENCE_CHIP]]
    return [replace(base.with_device(chip=chip, vdd_rel=v), policy=pol, ber=None)
            for pol in policies for chip in ("chip1", "chip2") for v in volts]


def voltage_cases(policies: Sequence[str], base: Case) -> list[Case]:
    return [replace(base.with_device(chip=chip, vdd_rel=v), policy=pol, ber=None)
            for pol in policies for chip in ("chip1", "chip2") for v in VOLTAGE_GRID]


PROTECTION_GRID = (0.77, 0.73, 0.70, 0.68, 0.66, 0.64)
"""Where protection matters: from the paper's 0.77 Vmin down past where BERRY breaks."""
UNSIGNED = {"unsigned_activations": True}
SCHEMES: dict[str, dict[str, Any]] = {
    "none": {},
    "unsigned": UNSIGNED,
    "ecc-weights": {"ecc": "weights"},
    "ecc-all": {"ecc": "all"},
    "ecc-all-zero": {"ecc": "all", "uncorrectable": "zero"},
    "write-verify": {"write_verify": True},
    "unsigned+ecc-all": {**UNSIGNED, "ecc": "all"},
    "unsigned+write-verify+ecc-activations": {**UNSIGNED, "ecc": "activations",
                                              "write_verify": True},
    "unsigned+write-verify+remap-activations": {**UNSIGNED, "write_verify": True,
                                                "remap_activations": True},
}
"""The protection schemes compared: the device options each sets (the unsigned activation
decoding and the SRAM protection), the others at their defaults."""
SCHEME_FIELDS = tuple(dict.fromkeys(name for scheme in SCHEMES.values() for name in scheme))
"""The device options the schemes set."""


def with_scheme(device: DeviceSpec, name: str) -> DeviceSpec:
    """`device` with the decoding and protection of scheme `name` alone."""
    plain = {f: getattr(FAULT_FREE, f) for f in SCHEME_FIELDS}
    return replace(device, **{**plain, **SCHEMES[name]})


def scheme_of(case: Case) -> str:
    """The name of a case's scheme in SCHEMES."""
    return next(name for name in SCHEMES if with_scheme(case.device, name) == case.device)


def protection_cases(policies: Sequence[str], base: Case) -> list[Case]:
    """Per policy and chip: the unprotected policy at nominal supply (the error-free
    reference of the 85 % criterion: at nominal no scheme changes anything), then every
    scheme across PROTECTION_GRID."""
    cases = []
    for pol in policies:
        for chip in ("chip1", "chip2"):
            cases.append(scheme_case(base, pol, chip, Chip.load(chip).nominal_rel, "none"))
            cases += [scheme_case(base, pol, chip, v, name)
                      for name in SCHEMES for v in PROTECTION_GRID]
    return cases


def scheme_case(base: Case, policy: str, chip: str, vdd_rel: float, scheme: str) -> Case:
    """`base` with `policy` on `chip` at `vdd_rel` under protection scheme `scheme`."""
    device = replace(base.device, chip=chip, vdd_rel=vdd_rel)
    return replace(base, policy=policy, ber=None, device=with_scheme(device, scheme))


GRIDS = {"robustness": robustness_cases, "chips": chip_cases, "voltage": voltage_cases,
         "protection": protection_cases}


def _write_json(path: Path, obj: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj))


def _read_task(path: Path) -> list[dict[str, Any]]:
    """The rows of one finished task (its file is written atomically, so only damage from
    outside makes it unreadable)."""
    try:
        return json.loads(path.read_text())["rows"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise BerryError(f"{path}: unreadable task file ({exc}); delete it and run the same "
                         "sweep command again to redo that task") from None


def check_sweep(cases: Sequence[Case], maps: int) -> None:
    """Every bad-input check of a sweep, before anything is written."""
    check_count("--maps", maps, MAX_MAPS)
    for case in {replace(c, ber=0.0 if c.ber is not None else None) for c in cases}:
        validate_case(case)


def claim_sweep_dir(out_dir: Path, grid: str, force: bool = False) -> Path:
    """The directory of `sweep GRID`, marked as such in its run.json: a sweep of the same
    grid continues (task by task), a directory another command or another grid made is
    refused in one line (`runio.claim_dir`), unless `force` replaces it."""
    command = f"sweep {grid}"

    def guess(out: Path) -> tuple[str, Any] | None:
        made = guess_maker(out, command, command_of)
        return (command, None) if made is not None and made[0] == "sweep" else made

    return claim_dir(out_dir, command, {"grid": grid}, force, guess)


def run_sweep(cases: Sequence[Case], maps: int, out_dir: Path, workers: int | None = None,
              scheduler: Any = None, progress: bool = True) -> list[dict[str, Any]]:
    """Runs every (case, map) task not yet on disk, then summarises each case."""
    check_sweep(cases, maps)
    tasks_dir = out_dir / "tasks"
    try:
        tasks_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BerryError(f"cannot create the sweep directory {tasks_dir}: {exc.strerror}") from None
    tasks = [(c, k) for c in cases for k in range(maps)]
    todo = [t for t in tasks if not (tasks_dir / f"{task_id(*t)}.json").is_file()]
    with tqdm(total=len(tasks), initial=len(tasks) - len(todo), disable=not progress,
              unit="map", desc="sweep") as bar:
        for i, rows in run_tasks(run_task, todo, workers, scheduler):
            case, k = todo[i]
            _write_json(tasks_dir / f"{task_id(case, k)}.json",
                        {"case": case.to_dict(), "map": k, "rows": rows})
            bar.update()
    summaries = []
    for case in cases:
        per_map = [_read_task(tasks_dir / f"{task_id(case, k)}.json") for k in range(maps)]
        summaries.append(summarize(case, per_map))
    write_csv(out_dir / "summary.csv", summaries)
    return summaries
