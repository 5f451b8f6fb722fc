"""Deploy a policy on faulty hardware and fly seeded missions: `berry-edge evaluate`.

One task is one fault map: die k of a chip at a voltage (its persistent fault map corrupts
every weight and activation read), or random bit-error map k at rate p. A task flies E
missions with batched greedy inference and returns one row per episode. Tasks are seeded by
identity, never by position: map k's bit-error pattern and mission seeds depend only on k
(and p nests: the flips at a lower p are a subset of those at a higher p), so two policies
evaluated on the same case fly the same maps and missions (paired comparisons), and any
subset of tasks re-runs bit-identically on any number of processes.

Random-error maps are persistent like a chip's (`PersistentBitErrors`): the flipped weight
bits are fixed for the map, and each activation buffer has fixed flipped positions, the same
for every sample. With `ber_means="faulty_cell_fraction"` the map's p is read as a fraction
of stuck cells instead (`StuckAtBitErrors`, bits wrong at about p / 2): the ablation's
variant.

A worker keeps what does not depend on the map from one task to the next (the parsed policy,
its environments, the error-free device of the random-error maps): the rows are those of
tasks started from nothing, and a task of 2 missions costs a fifth less.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from berry_edge.accelerator import FAULT_FREE, Accelerator, DeviceSpec
from berry_edge.accelerator.spec import DEVICE_FIELDS
from berry_edge.blas import one_blas_thread
from berry_edge.constants import REFERENCE_CHIP, REPORT_SEED_BASE
from berry_edge.errors import BerryError
from berry_edge.experiments.backends import run_tasks
from berry_edge.filecache import settled_version
from berry_edge.hw.biterrors import PersistentBitErrors, StuckAtBitErrors
from berry_edge.hw.chip import Chip
from berry_edge.hw.protection import protection_label
from berry_edge.hw.systolic import DEFAULT_ARRAY, ArrayConfig, network_cost
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.flight import Airframe, Compute
from berry_edge.nn.network import Network
from berry_edge.nn.summary import load_policy
from berry_edge.resources import resolve
from berry_edge.rl.rollout import check_policy_fits, fly_missions
from berry_edge.stats import wilson

RANDOM_MAP_SEED = 0xBE22
"""Root seed of the random bit-error maps (the same for every policy: paired maps)."""
MISSIONS_AT_ONCE = 32
"""Missions a task flies side by side, with batched inference (`fly_missions`)."""


CASE_DEVICE_FIELDS = tuple(f for f in DEVICE_FIELDS if f not in ("die", "steer_masters"))
"""The device options of an evaluation: all but the die (the map index is) and the steering
(a deployment learns nothing)."""


@dataclass(frozen=True)
class Case:
    """What one evaluation deploys: a policy on a device (a chip at a vdd), or on the
    error-free device at random BER p. Map k of a case is die k of its device (the
    device's own `die` is not used). A random-BER case's device has no chip; its
    `activation_faults` says whether the flips reach the activations too, and SRAM
    protection acts on a chip only."""

    policy: str
    device: DeviceSpec = FAULT_FREE
    ber: float | None = None
    world: str = "medium"
    uav: str = "crazyflie"
    episodes: int = 10
    seed_offset: int = 0
    """Shifts the mission seeds (0: the report maps)."""
    ber_means: str = "bit_error_rate"
    """What a random case's `ber` is: the bit error rate (bits flipped at p, the paper's
    BErr_p) or 'faulty_cell_fraction' (cells stuck at random values w.p. p)."""

    def with_device(self, **changes: Any) -> Case:
        """The same case on its device with `changes` (DeviceSpec fields)."""
        return replace(self, device=replace(self.device, **changes))

    def to_dict(self) -> dict[str, Any]:
        """The case as task files, task ids and summaries record it: flat, its device's
        options by name and its protection as one nested record (the layout from before
        the device had its own type, which the stored task ids are digests of)."""
        d = self.device
        return {"policy": self.policy, "chip": d.chip, "vdd_rel": d.vdd_rel, "ber": self.ber,
                "world": self.world, "uav": self.uav, "episodes": self.episodes,
                "activation_faults": d.activation_faults,
                "unsigned_activations": d.unsigned_activations, "seed_offset": self.seed_offset,
                "protection": asdict(d.protection), "ber_means": self.ber_means}


def case_vdd(case: Case) -> float:
    """The supply of a case in multiples of V_min (for --ber: where chip 1's bit error rate
    reaches the case's)."""
    if case.device.chip is not None:
        return float(case.device.vdd_rel)
    ref = Chip.load(REFERENCE_CHIP)
    if not case.ber:
        return ref.nominal_rel
    rate = case.ber if case.ber_means == "bit_error_rate" else 0.5 * case.ber
    return min(ref.nominal_rel, ref.curve.vdd_at(rate))


def mission_seeds(case: Case, map_index: int) -> list[int]:
    base = REPORT_SEED_BASE + case.seed_offset + map_index * case.episodes
    return list(range(base, base + case.episodes))


_kept = threading.local()


def on_board(net: Network, array: ArrayConfig = DEFAULT_ARRAY) -> Compute:
    """What the flight chain needs of a deployed network: its batch-1 systolic cost on
    `array`, which sets the accelerator's compute power and command latency."""
    return Compute.of(net.name, network_cost(net.gemm_shapes(batch=1), array))


def warm_envs(case: Case, vdd: float, count: int, compute: Compute) -> list[UavNavEnv]:
    """`count` environments of the case's world and UAV at `vdd` with `compute` on board,
    kept by this thread for its next task of the same versions of the world and UAV files,
    the same vdd and network cost (a worker's tasks mostly are): reset(seed=) makes each
    episode anew, so a kept environment flies a mission exactly as a new one."""
    files = (resolve("sim/worlds", case.world, ".yaml", "world"),
             resolve("sim/uavs", case.uav, ".yaml", "uav"))
    versions = [settled_version(path) for path in files]
    key = None if None in versions else (*versions, vdd, compute)  # just written: never kept
    kept = getattr(_kept, "envs", None)
    if kept is None or key is None or kept[0] != key:
        kept = _kept.envs = (key, [])
    envs = kept[1]
    envs += [UavNavEnv(case.world, case.uav, vdd=vdd, compute=compute)
             for _ in range(count - len(envs))]
    return envs[:count]


def warm_error_free_accelerator(net: Network, device: DeviceSpec) -> Accelerator:
    """The error-free `device` (no chip) with `net` deployed, kept by this thread for its
    next task of the same network and device (the random-error maps' bit flips are applied
    to its reads, never written into it, so every map of a case deploys the same device)."""
    kept = getattr(_kept, "accelerator", None)
    if kept is None or kept[0] is not net or kept[1] != device:
        kept = _kept.accelerator = (net, device,
                                    Accelerator.from_spec(device, net, inference=True))
    return kept[2]


def deployed_network(policy: str) -> Network:
    """The policy's float32 network, shared and read-only (`load_policy(copy=False)`): a
    deployment reads its masters and never changes them."""
    net = load_policy(policy, copy=False)
    if any(v.dtype != np.float32 for v in net.params().values()):
        net = net.clone().astype(np.float32)
    return net


@one_blas_thread()
def run_task(case: Case, map_index: int) -> list[dict[str, Any]]:
    """Flies the case's missions on fault map `map_index`: one row per episode."""
    net = deployed_network(case.policy)
    vdd = case_vdd(case)
    seeds = mission_seeds(case, map_index)
    envs = iter(warm_envs(case, vdd, min(MISSIONS_AT_ONCE, len(seeds)), on_board(net)))

    def make_env():
        return next(envs)

    if case.device.chip is not None:
        acc = Accelerator.from_spec(case.device.on_die(map_index), net, inference=True)
        ber = acc.chip.ber(vdd)
        q_function = acc.q_values
    else:
        acc = warm_error_free_accelerator(net, case.device)
        ber = float(case.ber or 0.0)
        kind = (StuckAtBitErrors if case.ber_means == "faulty_cell_fraction"
                else PersistentBitErrors)
        flips = kind(ber, RANDOM_MAP_SEED, map_index,
                     activations=case.device.activation_faults)

        def q_function(obs):
            if not ber:
                return acc.q_values(obs)
            return acc.forward(obs, "q", flips)[0]

    infos = fly_missions(q_function, make_env, seeds, parallel=MISSIONS_AT_ONCE)
    return [{"policy": case.policy, "chip": case.device.chip or "random", "die": map_index,
             "vdd_rel": round(vdd, 6), "ber": ber, "world": case.world, "uav": case.uav,
             "seed": i["seed"], "success": int(i["success"]), "collided": int(i["collided"]),
             "steps": i["steps"], "flight_distance_m": i["flight_distance_m"],
             "flight_time_s": i["flight_time_s"], "flight_energy_J": i["flight_energy_J"]}
            for i in infos]


def run_all(tasks: Sequence[tuple[Case, int]], workers: int | None = None,
            scheduler: Any = None, progress: bool = False, desc: str | None = None
            ) -> list[list[dict[str, Any]]]:
    """Runs (case, map) tasks locally or on Dask; results in task order. The progress bar
    counts missions (`mission_bar`)."""
    results: list[Any] = [None] * len(tasks)
    with mission_bar(tasks, progress, desc) as bar:
        for i, rows in run_tasks(run_task, tasks, workers, scheduler):
            results[i] = rows
            bar.update(tasks[i][0].episodes)
    return results


def mission_bar(tasks: Sequence[tuple[Case, int]], progress: bool, desc: str | None) -> tqdm:
    """The progress bar of an evaluation: the missions of `tasks` (each task a map flown
    case.episodes times), not the tasks, whose count says little when they are few."""
    return tqdm(total=sum(case.episodes for case, _ in tasks), disable=not progress,
                unit="mission", desc=desc)


def validate_case(case: Case) -> Case:
    """Loads everything once in the parent so bad input fails fast with one clear line."""
    check_policy_fits(case.policy, case.world, case.uav)
    if (case.device.chip is None) == (case.ber is None):
        raise BerryError("give either --chip with --vdd, or --ber")
    if case.device.steer_masters:
        raise BerryError("steer_masters acts on a learner's write-backs: an evaluation "
                         "deploys without it")
    if case.ber is not None and not 0.0 <= case.ber <= 1.0:
        raise BerryError(f"--ber must be in [0, 1], got {case.ber}")
    if case.ber_means not in ("bit_error_rate", "faulty_cell_fraction"):
        raise BerryError(f"ber_means must be bit_error_rate or faulty_cell_fraction, got "
                         f"{case.ber_means!r}")
    if case.device.chip is not None:
        Chip.load(case.device.chip).check_vdd(case.device.vdd_rel)
    elif case.device.protection.any:
        raise BerryError("SRAM protection (ECC, write-verify, remap) acts on a chip's SRAM: "
                         "give --chip with --vdd")
    check_count("--episodes", case.episodes, MAX_EPISODES)
    return case


MAX_MAPS = 100_000
"""More fault maps per case than anyone flies (and a bound on the task lists built)."""
MAX_EPISODES = 100_000
"""Likewise missions per map."""


def check_count(flag: str, value: int, most: int) -> None:
    """A count of maps or missions: from 1 to `most`, else one line naming the option."""
    if value < 1:
        raise BerryError(f"{flag} must be >= 1, got {value}")
    if value > most:
        raise BerryError(f"{flag} must be at most {most:,}, got {value:,}")


def summarize(case: Case, rows_per_map: Sequence[Sequence[dict[str, Any]]]) -> dict[str, Any]:
    """Success rate (mean and spread over maps, and the 95 % Wilson interval over all the
    missions, taken as independent: the missions of one map share its faults, so where maps
    differ it is too narrow; `reproduce` bootstraps over maps instead),
    flight figures of the successful missions (NaN when none succeeded), missions per
    battery, BER and processing energy savings (with the protection's energy overhead per
    inference charged)."""
    per_map = [np.mean([r["success"] for r in rows]) for rows in rows_per_map]
    rows = [r for m in rows_per_map for r in m]
    ok = [r for r in rows if r["success"]]

    def mean_of_successes(key: str) -> float:  # NaN when no mission succeeded
        return float(np.mean([r[key] for r in ok])) if ok else math.nan

    vdd = case_vdd(case)
    airframe = Airframe.load(case.uav)
    energy = mean_of_successes("flight_energy_J")
    sr = float(np.mean(per_map))
    low, high = wilson(sum(int(r["success"]) for r in rows), len(rows))
    ref = Chip.load(case.device.chip or REFERENCE_CHIP)
    savings = ref.energy_savings(vdd)
    protection = case.device.protection
    if protection.any:
        cost = network_cost(load_policy(case.policy).gemm_shapes(1))
        base = cost.energy_j(ref.nominal_volts, ref.nominal_volts)
        savings *= base / (base + protection.energy_overhead_j(cost))
    return {
        **{k: v for k, v in case.to_dict().items() if k not in ("seed_offset", "protection")},
        "protection": protection_label(protection),
        "vdd_rel": vdd, "vdd_volts": vdd * ref.vmin_volts, "maps": len(rows_per_map),
        "episodes_total": len(rows),
        "success_rate": sr,
        "success_rate_std": float(np.std(per_map, ddof=1)) if len(per_map) > 1 else 0.0,
        "success_rate_ci95_low": low,
        "success_rate_ci95_high": high,
        "flight_distance_m": mean_of_successes("flight_distance_m"),
        "flight_time_s": mean_of_successes("flight_time_s"),
        "flight_energy_J": energy,
        "missions": airframe.missions(sr, energy) if ok else 0.0,
        "ber": rows[0]["ber"] if rows else case.ber,
        "energy_savings_vs_nominal": savings,
    }


def evaluate(case: Case, maps: int, workers: int | None = None, scheduler: Any = None,
             progress: bool = False) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Per-episode rows and the summary of `case` over fault maps 0 .. maps-1."""
    check_count("--maps", maps, MAX_MAPS)
    validate_case(case)
    results = run_all([(case, k) for k in range(maps)], workers, scheduler, progress)
    return [r for m in results for r in m], summarize(case, results)



