"""Progress bars that reflect the work: an evaluation counts missions (not maps or
policies), and learning with the guard shows the windows and the updates it holds back."""

from typing import ClassVar

import berry_edge.experiments.evaluate as evaluate_mod
from berry_edge.experiments.evaluate import Case, run_all
from berry_edge.experiments.learning import guard_postfix, learning_bar
from berry_edge.rl.config import LearnConfig
from berry_edge.rl.guard import PolicyGuard


class _Bar:
    """Stands in for tqdm: records how it was built and what it counted."""

    made: ClassVar[list["_Bar"]] = []

    def __init__(self, **kwargs):
        self.kwargs, self.n = kwargs, 0
        _Bar.made.append(self)

    def update(self, n=1):
        self.n += n

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_the_evaluation_bar_counts_missions(monkeypatch):
    def fake_tasks(fn, tasks, workers, scheduler):
        for i, (case, k) in enumerate(tasks):
            yield i, [{"map": k}] * case.episodes

    monkeypatch.setattr(evaluate_mod, "run_tasks", fake_tasks)
    monkeypatch.setattr(evaluate_mod, "tqdm", _Bar)
    _Bar.made.clear()
    tasks = [(Case(policy="p", ber=0.0, episodes=3), k) for k in range(4)]
    tasks.append((Case(policy="q", ber=0.0, episodes=5), 0))
    run_all(tasks, workers=1, progress=True)
    bar = _Bar.made[0]
    assert bar.kwargs["unit"] == "mission" and bar.kwargs["total"] == 4 * 3 + 5
    assert bar.n == bar.kwargs["total"]


class _Agent:
    updates = 7

    def due_updates(self, env_step):
        return 4 if env_step > 100 else 0


def test_the_learning_bar_shows_the_guards_windows_and_updates_owed():
    guard = PolicyGuard(window=5, confidence=0.9, rollback_confidence=0.99)
    for success in (True, False, True):
        guard.record(success)
    assert guard_postfix(guard, _Agent(), 200) == {"windows": 0, "window": "3/5",
                                                   "updates": 7, "owed": 4}
    guard.closed.append(guard.current)
    assert guard_postfix(guard, _Agent(), 200, updating=True)["updating"] == 4
    assert guard_postfix(guard, _Agent(), 200)["windows"] == 1


def test_the_learning_bar_counts_the_runs_steps(monkeypatch):
    import berry_edge.experiments.learning as learning_mod

    monkeypatch.setattr(learning_mod, "tqdm", _Bar)
    bar = learning_bar(LearnConfig(steps=321), "chip2", 20, progress=True)
    assert {k: bar.kwargs[k] for k in ("total", "initial", "unit", "disable")} == {
        "total": 321, "initial": 20, "unit": "step", "disable": False}
