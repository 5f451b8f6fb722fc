"""The main job, `berry-edge learn --chip chip2 --vdd 0.70`: learn on the device, then the
paper's on-device table.

`learn` composes the on-device learning (`berry_edge.experiments.learning`: setup, loop,
checkpoint and resume of the learner, `berry_edge.rl.ondevice`) with the evaluation of three
policies on the same die and the same missions: the on-device policy and the offline BERRY
policy at vdd, and the classical policy at nominal 1 V. It adds report.json, table.txt and
learning.png to the run directory. Its inputs are checked once, before anything is written
(`check_inputs`, whose `LearnJob` the job then runs).

Learning energy two ways: `learning_compute_J`, the processor's energy for the learning steps
at vdd with the step time stretched by the lower clock (berry_edge.hw.energy.
learning_compute_energy_J), which is what the paper's on-device table reports (one constant
fits its four numbers within 1.8 %), and `learning_flight_J`, the flight energy of the learning
episodes. `learning_energy_J` stays their measured predecessor: flight plus the emulated
accelerator's own processing energy.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from berry_edge import stats
from berry_edge.accelerator import DeviceSpec
from berry_edge.errors import BerryError
from berry_edge.experiments.evaluate import Case, run_all, summarize, validate_case
from berry_edge.experiments.learning import learn_on_device
from berry_edge.hw.chip import Chip
from berry_edge.hw.energy import learning_compute_energy_J
from berry_edge.rl.config import LearnConfig
from berry_edge.rl.plots import plot_on_device
from berry_edge.rl.rollout import check_policy_fits
from berry_edge.runio import write_text_atomic

PAPER_WARM_START = "c3f2-berry"
"""The warm start the paper's mode names (on_device_berry, offline_berry) describe."""
REPORT_FILE = "report.json"
TABLE_FILE = "table.txt"
LEARNING_NOTE = ("learning compute J: the processor's energy for the learning steps at vdd (the "
                 "paper's learning energy); learning flight J: flying the learning episodes")


MAX_BER = 0.5
"""The highest BER a learning run accepts: at 50 % random data reads as noise."""


def row_label(mode: str, warm_start: str) -> str:
    """A row's name in table.txt: its mode, the paper's names, for a warm start from the
    shipped BERRY policy; from any other policy (an imported SB3 DQN, a checkpoint) the two
    rows that fly it name it by its file stem ("on_device from dqn", "offline dqn"), since
    "berry" would say it was trained error-aware when it may not have been."""
    stem = Path(warm_start).stem
    if stem == PAPER_WARM_START:
        return mode
    return {"on_device_berry": f"on_device from {stem}", "offline_berry": f"offline {stem}"
            }.get(mode, mode)


@dataclass(frozen=True, eq=False)
class LearnJob:
    """A learning job whose inputs passed every check (`check_inputs`): its config and its
    chip's profile."""

    cfg: LearnConfig
    chip: Chip

    def on_die(self, die: int) -> LearnJob:
        """The single-die job of die `die` (the same chip and checks)."""
        return LearnJob(self.cfg.on_die(die), self.chip)


def check_inputs(cfg: LearnConfig) -> LearnJob:
    """Every bad-input check of the job, before anything is written, each a one-line
    BerryError: the config, the chip and the vdd in its range (with a BER below
    MAX_BER), the warm start (a Q-network the world and airframe fit) and the baseline."""
    cfg.validate()
    vdd = cfg.device.vdd_rel
    chip = Chip.load(cfg.device.chip)
    chip.check_vdd(vdd)
    ber = chip.ber(vdd)
    if ber >= MAX_BER:
        raise BerryError(f"at {vdd:g} Vmin chip {chip.name}'s BER is {ber:.0%}: random data "
                         f"reads as noise (give a vdd where the BER is below {MAX_BER:.0%})")
    net = check_policy_fits(cfg.init_from, cfg.world, cfg.uav)
    if net.outputs != "q_values":
        raise BerryError(f"--from {cfg.init_from}: its outputs are an actor-critic policy's "
                         f"{net.outputs} (imported from PPO / A2C), not Q-values; on-device "
                         "learning is DQN's TD update and warm-starts from a Q-network only")
    validate_case(Case(policy=cfg.baseline, device=deployed(cfg.device), world=cfg.world,
                       uav=cfg.uav))
    return LearnJob(cfg, chip)


def checked(job: LearnJob | LearnConfig) -> LearnJob:
    """A job as it is; a config once its inputs are checked (`check_inputs`)."""
    return job if isinstance(job, LearnJob) else check_inputs(job)


def deployed(device: DeviceSpec) -> DeviceSpec:
    """The device the table's rows at vdd fly on: the learner's, but a deployment writes its
    codes and learns nothing, so it does not steer."""
    return replace(device, steer_masters=0.0)


def learn(job: LearnJob | LearnConfig, out_dir: Path, resume: bool = False,
          progress: bool = True, workers: int | None = None) -> dict[str, Any]:
    """Learns on the device for cfg.steps steps in the run directory `out_dir` (which
    exists), then evaluates the on-device, offline-BERRY and nominal classical policies on
    the same die and missions and writes the report. A config is checked first
    (`check_inputs`); a job was.

    `resume` continues an interrupted run in `out_dir`, which must have been started with
    the job's config, hold a checkpoint and not be finished yet (a BerryError otherwise: a
    finished run's report is never overwritten). `workers`: processes of the final
    evaluation (default: all cores)."""
    if resume and (out_dir / REPORT_FILE).is_file():
        raise BerryError(f"{out_dir} has already finished ({REPORT_FILE} is there)")
    job = checked(job)
    cfg, chip = job.cfg, job.chip
    learned = learn_on_device(cfg, chip, out_dir, resume, progress)
    report = on_device_table(cfg, chip, learned.path, learned.counters, progress, workers)
    report["learning_wall_time_s"] = round(learned.wall_time_s, 1)
    if learned.guard is not None:
        report["guard"] = learned.guard
    write_report(out_dir, report)
    return report


def on_device_table(cfg: LearnConfig, chip: Chip, policy_path: Path,
                    counters: dict[str, float], progress: bool = False,
                    workers: int | None = None) -> dict[str, Any]:
    """The paper's on-device table on this die: on-device vs offline BERRY at vdd, and the
    classical policy at nominal, all on the same die and the same missions (with
    protection, both policies at vdd run with it), plus the paired difference of the
    first two. The report names the device by the keys it always had (config.json beside
    it holds every device option), so the reports, and the reproduce task files holding
    them, read as before."""
    device = deployed(cfg.device)
    base = Case(policy=str(policy_path), device=device, world=cfg.world, uav=cfg.uav,
                episodes=cfg.eval_episodes)
    nominal = replace(device.unprotected(), vdd_rel=chip.nominal_rel)
    cases = {"on_device_berry": base,
             "offline_berry": replace(base, policy=cfg.init_from),
             "baseline": replace(base, policy=cfg.baseline, device=nominal)}
    results = run_all([(c, device.die) for c in cases.values()], workers, progress=progress,
                      desc=f"evaluate {len(cases)} policies x {cfg.eval_episodes} missions")
    rows = []
    for (mode, case), per_map in zip(cases.items(), results, strict=True):
        s = summarize(case, [per_map])
        rows.append({
            "mode": mode,
            "label": row_label(mode, cfg.init_from),
            "learning_steps": int(counters["env_step"]) if mode == "on_device_berry" else 0,
            "vdd_rel": "nominal_1V" if mode == "baseline" else round(device.vdd_rel, 4),
            "learning_energy_J": (round(counters["flight_J"] + counters["processing_J"], 1)
                                  if mode == "on_device_berry" else None),
            **learning_energies(counters, chip.to_volts(device.vdd_rel),
                                mode == "on_device_berry"),
            "processing_energy_savings_x": round(s["energy_savings_vs_nominal"], 2),
            "success_rate_percent": round(100 * s["success_rate"], 1),
            "flight_energy_J": (round(s["flight_energy_J"], 2)
                                if math.isfinite(s["flight_energy_J"]) else None),
            "missions": round(s["missions"], 2),
            "ber": s["ber"],
        })
    return {"chip": chip.name, "die": device.die, "vdd_rel": device.vdd_rel, "uav": cfg.uav,
            "world": cfg.world, "eval_missions": cfg.eval_episodes,
            "unsigned_activations": device.unsigned_activations,
            "learning_flight_energy_J": counters["flight_J"],
            "learning_processing_energy_J": counters["processing_J"],
            "write_verify": device.write_verify, "remap_activations": device.remap_activations,
            "on_device_vs_offline": paired_difference(results[0], results[1]),
            "rows": rows}


def paired_difference(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> dict[str, float]:
    """Success of policy a minus policy b on the same missions (mission i of both flown from
    the same seed), in points, with the half-width of its 95 % interval
    (`berry_edge.stats.paired_difference`), each rounded to 0.1 point."""
    paired = stats.paired_difference([x["success"] for x in a], [y["success"] for y in b])
    return {"diff_points": round(100 * paired.mean, 1),
            "ci95_points": round(100 * paired.half_width, 1)}


def learning_energies(counters: dict[str, float], vdd_volts: float, learned: bool
                      ) -> dict[str, float | None]:
    """The two learning-energy columns of a row (None for a row that did not learn)."""
    if not learned:
        return {"learning_compute_J": None, "learning_flight_J": None}
    return {"learning_compute_J": round(learning_compute_energy_J(int(counters["env_step"]),
                                                                   vdd_volts), 1),
            "learning_flight_J": round(counters["flight_J"], 1)}


def write_report(out_dir: Path, report: dict[str, Any]) -> None:
    """table.txt, the learning curve (learning.png) and report.json, each atomically;
    report.json last, because its presence marks the run finished."""
    write_text_atomic(out_dir / TABLE_FILE, format_table(report["rows"]) + "\n")
    plot_on_device(out_dir)
    write_text_atomic(out_dir / REPORT_FILE, json.dumps(report, indent=2) + "\n")


def format_table(rows: list[dict[str, Any]]) -> str:
    cols = ["mode", "learning_steps", "vdd_rel", "learning_compute_J", "learning_flight_J",
            "processing_energy_savings_x", "success_rate_percent", "flight_energy_J", "missions"]
    heads = ["mode", "steps", "vdd (Vmin)", "learning compute J", "learning flight J",
             "savings x", "success %", "flight J", "missions"]
    def cell(row: dict[str, Any], col: str) -> str:
        value = row.get("label", row["mode"]) if col == "mode" else row[col]
        return "" if value is None else str(value)

    cells = [[cell(r, c) for c in cols] for r in rows]
    widths = [max(len(h), *(len(row[i]) for row in cells)) for i, h in enumerate(heads)]
    line = "  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    out.append(LEARNING_NOTE)
    return "\n".join(out)
