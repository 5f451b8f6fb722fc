"""Learning-curve figures of a run directory (metrics.csv and eval.csv)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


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
    """Success rate (moving average) and cumulative learning energy over the on-device
    learning steps, saved as learning.png."""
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
                    label="learning energy")
        energy.set_ylabel("learning energy (J)", color="tab:red")
    ax.set_xlabel("on-device learning steps")
    ax.set_ylabel("success rate", color="tab:blue")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.set_title(f"on-device learning: {run_dir.name}")
    fig.tight_layout()
    path = run_dir / "learning.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
