"""TD losses: value and gradient wrt the predicted Q-values, averaged over the batch."""

from __future__ import annotations

import numpy as np


def huber_loss(pred: np.ndarray, target: np.ndarray, delta: float = 1.0
               ) -> tuple[float, np.ndarray]:
    """Huber (smooth L1) loss, mean over elements; returns (loss, dloss/dpred)."""
    err = pred - target
    small = np.abs(err) <= delta
    loss = np.where(small, 0.5 * err * err, delta * (np.abs(err) - 0.5 * delta))
    grad = np.where(small, err, delta * np.sign(err)) / err.size
    return float(loss.mean()), grad.astype(pred.dtype, copy=False)


def mse_loss(pred: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    """0.5 * squared error, mean over elements; returns (loss, dloss/dpred)."""
    err = pred - target
    return float(0.5 * np.mean(err * err)), (err / err.size).astype(pred.dtype, copy=False)
