"""A learner that judges itself: keep the best weights by the UAV's own missions, roll back.

On-device learning can make a die's policy worse (docs/training-notes.md, On-device learning).
The UAV knows the outcome of every learning mission, so it can measure its own policy without
the held-out report maps. `PolicyGuard` learns in windows:

- during a window the weights are frozen (the owed updates wait), so the window's missions are
  an unbiased sample of *those* weights' success on fresh training maps (with the learning
  exploration); the first window flies the warm start, so the offline policy's own rate on
  this die is measured first;
- when a window has `window` missions (and updates are owed) it closes, the owed updates run
  at once and the next window flies the new weights;
- a closed window's weights become the *incumbent* only if a one-sided pooled two-proportion
  z-test (`berry_edge.stats.rate_exceeds`) says they beat the incumbent's window at
  `confidence`; if the test says they are worse at
  `rollback_confidence`, learning rolls back to the incumbent's weights (Q and target) and
  goes on from there. Learning often dips before it recovers, so rolling back takes
  stronger evidence than adopting;
- at the end the incumbent is the policy deployed. It starts as the offline weights, so
  without significant evidence of improvement the die keeps its offline policy.

A pessimistic choice between a handful of candidates, each measured on its own missions:
the winner's curse of picking the best window is paid for by the test's margin.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from berry_edge.accelerator import Accelerator
from berry_edge.runio import arrays_under
from berry_edge.stats import rate_exceeds

PREFIX = "guard/"


@dataclass
class Window:
    """One window's weights as measured: the env step and update count it started at, and
    its missions' successes."""

    start_step: int
    updates: int
    successes: int = 0
    missions: int = 0

    @property
    def rate(self) -> float:
        return self.successes / self.missions if self.missions else 0.0

    def beats(self, other: Window, confidence: float) -> bool:
        """Whether this window's success rate is above `other`'s at `confidence` (the
        one-sided test, `berry_edge.stats.rate_exceeds`)."""
        return rate_exceeds(self.successes, self.missions, other.successes, other.missions,
                            confidence)


@dataclass
class PolicyGuard:
    """Windows, the incumbent and the rollback decisions of one learning run (see the module
    docstring). The incumbent's weights live here as copies of the Q and target masters."""

    window: int
    confidence: float
    rollback_confidence: float
    current: Window = field(default_factory=lambda: Window(0, 0))
    incumbent: Window | None = None
    closed: list[Window] = field(default_factory=list)
    rollbacks: int = 0
    best: dict[str, np.ndarray] = field(default_factory=dict)


    def record(self, success: bool) -> None:
        """A learning mission flown with the current window's weights."""
        self.current.successes += int(success)
        self.current.missions += 1

    def due(self, owed_updates: int) -> bool:
        """Closes the window now: it is full and learning has updates to make."""
        return self.current.missions >= self.window and owed_updates > 0

    def close(self, acc: Accelerator) -> None:
        """Judges the current window against the incumbent: adopts its weights, keeps them
        or rolls the accelerator's networks back to the incumbent's."""
        cand = self.current
        self.closed.append(cand)
        if self.incumbent is None or cand.beats(self.incumbent, self.confidence):
            self.incumbent = cand
            self.best = acc.weights_state()
        elif self.incumbent.beats(cand, self.rollback_confidence):
            acc.restore_weights(self.best)
            self.rollbacks += 1

    def open(self, env_step: int, updates: int) -> None:
        """The next window, flying the weights after `updates` updates from `env_step` on."""
        self.current = Window(env_step, updates)

    def finish(self, acc: Accelerator) -> Window | None:
        """Judges the last window (if it flew a mission) and puts the incumbent's weights in
        place for deployment; returns the incumbent."""
        if self.current.missions:
            self.close(acc)
            self.open(self.current.start_step, self.current.updates)
        if self.best:
            acc.restore_weights(self.best)
        return self.incumbent

    # -- checkpoint ----------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(JSON-able counters, arrays) that restore this guard exactly."""
        counters = {"current": asdict(self.current),
                    "incumbent": asdict(self.incumbent) if self.incumbent else None,
                    "closed": [asdict(w) for w in self.closed], "rollbacks": self.rollbacks}
        return counters, {PREFIX + k: v for k, v in self.best.items()}

    def restore(self, counters: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.current = Window(**counters["current"])
        self.incumbent = Window(**counters["incumbent"]) if counters["incumbent"] else None
        self.closed = [Window(**w) for w in counters["closed"]]
        self.rollbacks = counters["rollbacks"]
        self.best = {k: v.copy() for k, v in arrays_under(arrays, PREFIX).items()}

    def summary(self) -> dict[str, Any]:
        """What the guard measured and chose (for report.json)."""
        return {"window_missions": self.window, "confidence": self.confidence,
                "rollback_confidence": self.rollback_confidence,
                "windows": [asdict(w) for w in self.closed], "rollbacks": self.rollbacks,
                "deployed": asdict(self.incumbent) if self.incumbent else None}
