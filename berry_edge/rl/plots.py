"""Learning-curve figures of a run directory (metrics.csv and eval.csv)."""

from __future__ import annotations

import csv
import warnings
from pathlib import Path

import numpy as np

ENERGY_LABEL = "learning missions' flight + chip energy, cumulative"
"""The right axis of learning.png: metrics.csv's learning_energy_J."""


def _read(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        return {}
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows])
            for k in rows[0]}


def plot_learning_curve(run_dir: Path, window: int = 100) -> Path:
    """Training success (moving average over `window` episodes) and held-out selection
    success against env steps, saved as learning_curve.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    episodes, evals = _read(run_dir / "metrics.csv"), _read(run_dir / "eval.csv")
    fig, ax = plt.subplots(figsize=(7, 4))
    if episodes:
        success = episodes["success"]
        k = min(window, len(success))
        smooth = np.convolve(success, np.ones(k) / k, mode="valid")
        ax.plot(episodes["env_step"][k - 1:], smooth, label=f"training episodes ({k}-ep mean)")
    if evals:
        ax.plot(evals["env_step"], evals["success_rate"], "o-", label="held-out selection maps")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(run_dir.name)
    fig.tight_layout()
    path = run_dir / "learning_curve.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_on_device(run_dir: Path, window: int = 20) -> Path:
    """Success rate (moving average) and the cumulative energy of the learning missions
    (metrics.csv's learning_energy_J: their flight plus the chip's inference energy, almost all
    flight; not the table's `learning compute J`) over the on-device learning steps, saved
    as learning.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _read(run_dir / "metrics.csv")
    fig, ax = plt.subplots(figsize=(7, 4))
    if rows:
        k = min(window, len(rows["success"]))
        smooth = np.convolve(rows["success"], np.ones(k) / k, mode="valid")
        ax.plot(rows["env_step"][k - 1:], smooth, color="tab:blue",
                label=f"success ({k}-episode mean)")
        energy = ax.twinx()
        energy.plot(rows["env_step"], rows["learning_energy_J"], color="tab:red",
                    label=ENERGY_LABEL)
        energy.set_ylabel(f"{ENERGY_LABEL} (J)", color="tab:red")
    ax.set_xlabel("on-device learning steps")
    ax.set_ylabel("success rate", color="tab:blue")
    return _save_success_axes(fig, ax, f"on-device learning: {run_dir.name}",
                              run_dir / "learning.png")


def binned_success(run_dir: Path, steps: int, bins: int) -> np.ndarray:
    """Success rate of a run's learning missions per step bin (by the step each ended at);
    NaN where no mission ended in a bin."""
    rows = _read(run_dir / "metrics.csv")
    out = np.full(bins, np.nan)
    if not rows:
        return out
    index = np.minimum((rows["env_step"] - 1) * bins // max(steps, 1), bins - 1).astype(int)
    for b in range(bins):
        if (index == b).any():
            out[b] = rows["success"][index == b].mean()
    return out


def plot_on_device_dies(out_dir: Path, die_dirs: list[Path], steps: int,
                        references: dict[str, float] | None = None, bins: int = 12) -> Path:
    """Per-die mean and spread (standard deviation, min-max) of the learning missions'
    success rate over the on-device learning steps, and `references` (label: success
    rate, e.g. the report missions' means) as dashed lines, saved as learning.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = np.array([binned_success(d, steps, bins) for d in die_dirs])
    centers = (np.arange(bins) + 0.5) * steps / bins
    fig, ax = plt.subplots(figsize=(7, 4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN bin stays NaN
        mean, std = np.nanmean(rates, axis=0), np.nanstd(rates, axis=0)
        low, high = np.nanmin(rates, axis=0), np.nanmax(rates, axis=0)
    ax.fill_between(centers, low, high, color="tab:blue", alpha=0.12, label="min-max over dies")
    ax.fill_between(centers, mean - std, mean + std, color="tab:blue", alpha=0.25,
                    label="mean +- std over dies")
    ax.plot(centers, mean, "o-", color="tab:blue", label=f"mean over {len(die_dirs)} dies")
    for (label, rate), color in zip((references or {}).items(), ("tab:gray", "tab:green"),
                                    strict=False):
        ax.axhline(rate, ls="--", color=color, label=label)
    ax.set_xlabel(f"on-device learning steps (bins of {steps // bins})")
    ax.set_ylabel("success rate of the learning missions")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    return _save_success_axes(fig, ax, f"on-device learning over dies: {out_dir.name}",
                              out_dir / "learning.png")


def _save_success_axes(fig, ax, title: str, path: Path) -> Path:
    """A success-rate figure's common ending: 0..1 axis, grid, title, saved, closed."""
    import matplotlib.pyplot as plt

    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
