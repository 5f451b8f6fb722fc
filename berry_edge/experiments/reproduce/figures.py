"""The figures of `reproduce`: ours with 95 % bands (bootstrap over maps), the paper's
numbers as black crosses. Every figure's title carries the run's budget line."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from berry_edge.experiments.reproduce.stats import Comparison, Missions
from berry_edge.experiments.reproduce.tables import (
    SWEEP_VDD,
    WORLDS,
    Results,
    RobustVoltage,
    robustness_bers,
)
from berry_edge.nav.flight import Airframe
from berry_edge.reference import paper_table

ZERO_AT = 3e-5
"""Where p = 0 sits on the robustness figure's log axis."""


def _figure(res: Results, title: str, panels: int) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(max(4.6 * panels, 8.0), 4.0), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, panels))
    fig.suptitle(f"{title}\n{textwrap.fill(res.budget.label, 100)}", fontsize=8)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    return path


def _finite(values: np.ndarray) -> np.ndarray:
    """What a bar can draw: undefined values (no mission succeeded) as 0."""
    return np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)


def _paper_marks(ax, xs, ys) -> None:
    ax.plot(xs, ys, "kx", ms=7, label="paper")


def robustness(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    fig, (ax,) = _figure(res, "Success rate vs random bit-error rate", 1)
    bers = robustness_bers()
    xs = [p if p else ZERO_AT for p in bers]
    for scheme, label, color in (("classical_dqn", "classical DQN", "C0"),
                                 ("berry", "BERRY", "C1")):
        keys = [f"{scheme} p={p:g}" for p in bers]
        if all(k in res.missions for k in keys):
            est = np.array([res.success_estimate(k) for k in keys])
            ax.plot(xs, est[:, 0], marker="o", c=color, label=f"{label} (ours)")
            ax.fill_between(xs, est[:, 1], est[:, 2], color=color, alpha=0.2)
        ref = next(r for r in paper_table("success_rate_vs_ber") if r["scheme"] == scheme)
        ax.plot(xs, [float(v) for c, v in ref.items() if c != "scheme"], "x--", c=color,
                mec="k", lw=0.8, label=f"{label} (paper)")
    ax.set_xscale("log")
    ax.set_xticks(xs, ["0"] + [f"{100 * p:g} %" for p in bers[1:]])
    ax.set_xlabel("bit-error rate p (weights and activations)")
    ax.set_ylabel("success rate %")
    ax.legend(fontsize=7)
    return [_save(fig, out / "success_vs_ber.png")]


def _bars(ax, labels, ours, paper, ylabel) -> None:
    x = np.arange(len(labels))
    est = np.array([o if o is not None else (np.nan, np.nan, np.nan) for o in ours])
    err = np.abs(est[:, 1:] - est[:, :1]).T
    ax.bar(x, _finite(est[:, 0]), yerr=_finite(err), capsize=3, color="C0",
           alpha=0.8, label="ours (95 % CI)")
    for xi, o in zip(x, ours, strict=True):
        if o is None:
            ax.text(xi, 0.03, "not run", rotation=90, ha="center", va="bottom", fontsize=7,
                    transform=ax.get_xaxis_transform())
    _paper_marks(ax, x, paper)
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel(ylabel)


def _by_quantity(rows: list[Comparison], quantity: str) -> list[Comparison]:
    return [r for r in rows if r.quantity == quantity]


def _triples(rows: list[Comparison]) -> list[tuple[float, float, float] | None]:
    return [None if r.ours is None else (r.ours, r.low if r.low is not None else r.ours,
                                         r.high if r.high is not None else r.ours)
            for r in rows]


def chips(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    fig, axes = _figure(res, "BERRY on the profiled chips", 2)
    for ax, quantity in zip(axes, ("BERRY success rate %", "BERRY flight energy J"),
                            strict=True):
        mine = _by_quantity(rows, quantity)
        _bars(ax, [r.section.replace(" at ", "\n") for r in mine], _triples(mine),
              [float(r.paper) for r in mine], quantity)
    axes[0].legend(fontsize=7)
    return [_save(fig, out / "chips.png")]


def voltage(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    fig, axes = _figure(res, "BERRY across voltage (classical DQN at 1 V dotted)", 3)
    paper = paper_table("voltage_sweep")[1:]
    for ax, (label, metric, column, scale) in zip(axes, (
            ("success rate %", Missions.success_rate, "success_rate_percent", 100),
            ("flight energy J", Missions.flight_energy, "flight_energy_J", 1),
            ("missions per battery", Missions.missions, "missions", 1)), strict=True):
        for prefix, chip in (("", "chip 1"), ("chip2 ", "chip 2")):
            keys = [f"{prefix}berry@{v:g}" for v in SWEEP_VDD]
            if not all(k in res.missions for k in keys):
                continue
            est = np.array([res.success_estimate(k) if metric is Missions.success_rate else
                            res.estimate(lambda i, m=res.missions[k], f=metric, s=scale:
                                         s * f(m, i)) for k in keys])
            ax.plot(SWEEP_VDD, est[:, 0], marker="o", ms=3, label=f"BERRY, {chip}")
            ax.fill_between(SWEEP_VDD, est[:, 1], est[:, 2], alpha=0.2)
        if "classical@nominal" in res.missions:
            base = res.estimate(lambda i, m=res.missions["classical@nominal"], f=metric,
                                s=scale: s * f(m, i))
            ax.axhline(base[0], ls=":", c="gray", label="classical, 1 V")
        _paper_marks(ax, SWEEP_VDD, [float(r[column]) for r in paper])
        ax.set_xlabel("vdd (x Vmin)")
        ax.set_ylabel(label)
        ax.invert_xaxis()
    axes[0].legend(fontsize=7)
    return [_save(fig, out / "voltage.png")]


def environments(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    fig, axes = _figure(res, "Across environments: BERRY at its lowest robust voltage vs "
                             "classical at 1 V", 3)
    for ax, (label, metric) in zip(axes[:2], (("flight energy J", Missions.flight_energy),
                                              ("missions per battery", Missions.missions)),
                                   strict=True):
        x = np.arange(len(WORLDS))
        for shift, who in ((-0.2, "classical, 1 V"), (0.2, "BERRY, lowest robust vdd")):
            values = []
            for world in WORLDS:
                if f"{world} berry@nominal" not in res.missions:
                    values.append((np.nan, np.nan, np.nan))
                    continue
                crit = RobustVoltage(res, f"{world} ")
                fn = ((lambda i, c=crit, f=metric: f(c.classical, i)) if shift < 0 else
                      (lambda i, c=crit, f=metric: c.at_pick(f, i)))
                values.append(res.estimate(fn))
            v = np.array(values)
            ax.bar(x + shift, _finite(v[:, 0]), 0.4, label=who,
                   yerr=_finite(np.abs(v[:, 1:] - v[:, :1]).T), capsize=3)
        ax.set_xticks(x, [w if f"{w} berry@nominal" in res.missions else f"{w}\n(not run)"
                          for w in WORLDS])
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    mine = _by_quantity(rows, "lowest robust vdd (x Vmin)")
    _bars(axes[2], [r.section for r in mine], _triples(mine), [float(r.paper) for r in mine],
          "lowest robust vdd (x Vmin)")
    axes[2].set_ylim(0.6, 0.9)
    return [_save(fig, out / "environments.png")]


def uavs_models(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    fig, axes = _figure(res, "BERRY at 0.77 Vmin across UAVs and models", 2)
    for ax, quantity in zip(axes, ("BERRY flight energy reduction %",
                                   "BERRY missions increase %"), strict=True):
        mine = _by_quantity(rows, quantity)
        _bars(ax, [r.section.replace(" ", "\n") for r in mine], _triples(mine),
              [float(r.paper) for r in mine], quantity)
    axes[0].legend(fontsize=7)
    return [_save(fig, out / "uavs_models.png")]


def _running_success(curve: np.ndarray, grid: np.ndarray, window: int = 10) -> np.ndarray:
    """Success of the last `window` learning episodes, at each step of `grid`."""
    ends, success = curve[:, 0], curve[:, 1]
    cumulative = np.concatenate([[0.0], np.cumsum(success)])
    i = np.arange(len(success))
    mean = (cumulative[i + 1] - cumulative[np.maximum(i + 1 - window, 0)]) / np.minimum(
        i + 1, window)
    return np.interp(grid, ends, mean)


def _learned_steps(learned: dict) -> int:
    """The learning steps a run took (its report's on-device row), not the paper's."""
    return int(next(r["learning_steps"] for r in learned["report"]["rows"]
                    if r["mode"] == "on_device_berry"))


def on_device(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    if not res.learned:
        return []
    vdds = sorted({key.split("@")[1].split()[0] for key in res.learned}, reverse=True)
    fig, axes = _figure(res, "On-device learning on chip 2 (Tello): success of the last 10 "
                             "learning episodes, mean over dies", len(vdds))
    for ax, vdd in zip(axes, vdds, strict=True):
        runs: dict[str, list[np.ndarray]] = {}
        steps: dict[str, set[int]] = {}
        for key, learned in res.learned.items():
            if f"@{vdd} " in key:
                curve = np.array(learned["curve"], dtype=float).reshape(-1, 2)
                if len(curve):
                    runs.setdefault(key.split(" @")[0], []).append(curve)
                    steps.setdefault(key.split(" @")[0], set()).add(_learned_steps(learned))
        for paper, curves in sorted(runs.items()):
            grid = np.linspace(1, max(c[-1, 0] for c in curves), 100)
            mean = np.mean([_running_success(c, grid) for c in curves], axis=0)
            ran = "/".join(str(n) for n in sorted(steps[paper]))
            paper, guarded = paper.removeprefix("guarded "), paper.startswith("guarded ")
            label = (f"{ran} steps" + ("" if f"{ran} steps" == paper else f" (paper: {paper})")
                     + (", guarded learner" if guarded else ""))
            dies = f"{len(curves)} die" + ("s" if len(curves) > 1 else "")
            ax.plot(grid, 100 * mean, label=f"{label}, {dies}")
        ax.set_title(f"{vdd} Vmin", fontsize=9)
        ax.set_xlabel("learning steps")
        ax.set_ylabel("success % (learning episodes)")
        ax.legend(fontsize=7)
    return [_save(fig, out / "learning_curves.png")]


def flight_chain(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    fig, axes = _figure(res, "The flight chain across voltage (Crazyflie; paper: 1.28 and "
                             "0.79 Vmin)", 3)
    grid = np.linspace(0.64, 1.43, 60)
    chains = [Airframe.load("crazyflie").chain(v) for v in grid]
    platforms = {r["key"]: float(r["value"]) for r in paper_table("platforms")}
    for ax, (label, attr, key) in zip(axes, (("heatsink g", "heatsink_g", "heatsink_g"),
                                             ("max acceleration m/s^2", "a_max_mps2",
                                              "acceleration_mps2"),
                                             ("safe velocity m/s", "v_safe_mps",
                                              "safe_velocity_mps")), strict=True):
        ax.plot(grid, [getattr(c, attr) for c in chains], label="ours")
        _paper_marks(ax, [1.28, 0.79], [platforms[f"{key}_at_1.28vmin"],
                                        platforms[f"{key}_at_0.79vmin"]])
        ax.set_xlabel("vdd (x Vmin)")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    return [_save(fig, out / "flight_chain.png")]


def ablation(res: Results, rows: list[Comparison], out: Path) -> list[Path]:
    """The robust-BER ratio per configuration with its interval; the paper's as a line."""
    measured = [r for r in rows if r.ours is not None]
    if not measured:
        return []
    fig, (ax,) = _figure(res, "Robust BER ratio BERRY / classical per configuration", 1)
    ys = np.arange(len(measured))[::-1]
    ax.errorbar([r.ours for r in measured], ys, fmt="o", capsize=4,
                xerr=[[r.ours - r.low for r in measured], [r.high - r.ours for r in measured]])
    ax.axvline(float(measured[0].paper), color="k", ls="--", lw=0.8, label="paper")
    ax.axvline(1.0, color="gray", lw=0.8)
    ax.set_xscale("log")
    ax.set_yticks(ys, [r.section for r in measured], fontsize=7)
    ax.set_xlabel("robust BER ratio (95 % interval, paired bootstrap over maps)")
    ax.legend(fontsize=7)
    return [_save(fig, out / "ratio.png")]


FIGURES = {"robustness": robustness, "chips": chips, "voltage": voltage,
           "environments": environments, "uavs-models": uavs_models, "on-device": on_device,
           "flight-chain": flight_chain, "ablation": ablation}
