"""Ctrl-C and SIGTERM: the first stops cleanly with what was saved and how to go on, the
second leaves at once; worker pools and the camera's cffi callback never swallow them.
(The learning and final-evaluation phases of `learn` are in tests/test_learn.py.)"""

import contextlib
import io
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import EASY_WORLD

from berry_edge import cli
from berry_edge.interrupts import Stopped, handle_signals, requested


def in_process(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(argv)
    return code, err.getvalue()


def signal_self(signum: int = signal.SIGINT):
    """A stand-in for a long step that receives a signal while it runs."""
    def stand_in(*args, **kwargs):
        os.kill(os.getpid(), signum)
        raise AssertionError("the signal should have stopped the run")
    return stand_in


def test_first_signal_raises_stopped_where_the_program_is():
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when started in the background
    with pytest.raises(Stopped) as info, handle_signals():
        os.kill(os.getpid(), signal.SIGTERM)
    assert info.value.exit_code == 143
    assert signal.getsignal(signal.SIGINT) is before  # restored


def test_a_deferring_loop_sees_the_request_and_the_block_around_it_stops_after_it():
    with pytest.raises(Stopped), handle_signals():
        with handle_signals(defer=True):
            os.kill(os.getpid(), signal.SIGINT)
            assert requested() == signal.SIGINT  # no exception inside the loop
        raise AssertionError("leaving the deferring block raises")


def test_second_signal_leaves_at_once_with_128_plus_the_signal():
    script = ("import os, signal, time\n"
              "from berry_edge.interrupts import handle_signals\n"
              "with handle_signals(defer=True):\n"
              "    os.kill(os.getpid(), signal.SIGINT)\n"
              "    os.kill(os.getpid(), signal.SIGTERM)\n"
              "    time.sleep(30)\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=20)
    assert result.returncode == 143
    assert "leaving now" in result.stderr and "Traceback" not in result.stderr


def test_the_camera_callback_hands_an_interrupt_on(monkeypatch, capfd):
    from berry_edge.nav import camera
    from berry_edge.nav.env import UavNavEnv

    class Interrupting(list):
        def append(self, value):
            raise KeyboardInterrupt

    env = UavNavEnv("medium", "crazyflie")
    env.reset(seed=0)
    monkeypatch.setattr(camera, "_TYPES", Interrupting())
    with pytest.raises(KeyboardInterrupt):
        env.step(0)
    assert "Exception ignored" not in capfd.readouterr().err


def ended(process) -> bool:
    """The process is gone. `is_alive` alone can say True for a process already reaped:
    when the pool's manager thread and `end_pool` wait for it at once, the one that loses
    the race never learns its exit status."""
    if not process.is_alive():
        return True
    try:
        os.kill(process.pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_pool_workers_ignore_ctrl_c_and_an_interrupt_ends_them():
    from berry_edge.experiments.backends import end_pool, process_pool

    pool = process_pool(2)
    assert pool.submit(signal.getsignal, signal.SIGINT).result(timeout=60) == signal.SIG_IGN
    processes = list(pool._processes.values())
    end_pool(pool)
    assert processes and all(ended(p) for p in processes)


def test_evaluate_interrupted_says_nothing_was_kept_and_the_command_again(monkeypatch):
    monkeypatch.setattr("berry_edge.experiments.evaluate.fly_missions", signal_self())
    argv = ["evaluate", "--policy", "c3f2-berry", "--ber", "0.01", "--maps", "1",
            "--episodes", "1", "--workers", "1"]
    code, err = in_process(argv)
    assert code == 130
    assert "keeps nothing" in err and f"start again with: berry-edge {' '.join(argv)}" in err
    assert "Traceback" not in err


def test_sweep_interrupted_counts_the_saved_tasks_and_resumes_with_the_same_command(
        monkeypatch, tmp_path):
    import berry_edge.experiments.sweep as sweep

    calls = []

    def fake_task(case, map_index):
        calls.append(map_index)
        if len(calls) == 3:
            signal_self()()
        return [{"success": 1, "collided": 0, "flight_energy_J": 50.0, "flight_time_s": 9.0,
                 "flight_distance_m": 15.0, "ber": case.ber}]

    monkeypatch.setattr(sweep, "run_task", fake_task)
    argv = ["sweep", "robustness", "--policies", "c3f2-berry", "--maps", "1", "--episodes",
            "1", "--workers", "1", "--out", str(tmp_path / "s")]
    code, err = in_process(argv)
    assert code == 130 and "2 of 18 tasks are saved" in err, err
    assert f"continue with the same command: berry-edge {' '.join(argv)}" in err
    code, err = in_process(argv)
    assert code == 0 and len(calls) == 3 + 16  # the two saved tasks are not run again


def test_train_interrupted_says_what_it_saved_and_resumes_to_the_same_numbers(
        monkeypatch, tmp_path, tiny_policy):
    import csv

    import berry_edge.runio as runio
    from berry_edge.nn.checkpoint import load_checkpoint

    argv = ["train", "--from", tiny_policy, "--world", EASY_WORLD, "--steps", "400", "--set",
            "learning_starts=64", "--set", "num_envs=2", "--set", "checkpoint_every=10",
            "--set", "eval_every=30", "--set", "eval_episodes=2", "--set", "buffer_size=500",
            "--no-progress", "--out"]
    assert in_process([*argv, str(tmp_path / "whole")])[0] == 0
    real, saves = runio.save_arrays, []

    def save_then_interrupt(*args, **kwargs):
        real(*args, **kwargs)
        saves.append(1)
        if len(saves) == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    out = tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(runio, "save_arrays", save_then_interrupt)
        code, err = in_process([*argv, str(out)])
    assert code == 143, err
    assert f"{out / 'state.npz'} holds update 30 at step" in err
    assert f"resume with: berry-edge train --resume {out}" in err
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored after the call
    code, err = in_process(["train", "--resume", str(out), "--no-progress"])
    assert code == 0, err

    def rows(run, name):  # update_ms is a wall time
        with (run / name).open() as fh:
            return [{k: v for k, v in r.items() if k != "update_ms"} for r in csv.DictReader(fh)]

    for name in ("metrics.csv", "eval.csv"):
        assert rows(out, name) == rows(tmp_path / "whole", name)
    for name in ("last.npz", "best.npz"):
        a, b = (load_checkpoint(run / name).network.params() for run in (out, tmp_path / "whole"))
        assert all(np.array_equal(a[k], b[k]) for k in a)


def test_learn_interrupted_while_writing_the_report_resumes(monkeypatch, tmp_path,
                                                            tiny_policy):
    import berry_edge.experiments.ondevice as ondevice

    out = tmp_path / "run"
    argv = ["learn", "--chip", "chip2", "--vdd", "0.66", "--from", tiny_policy, "--baseline",
            tiny_policy, "--world", EASY_WORLD, "--steps", "120", "--episodes", "1",
            "--workers", "1", "--no-progress", "--out", str(out)]
    with monkeypatch.context() as m:
        m.setattr(ondevice, "plot_on_device", signal_self())
        code, err = in_process(argv)
    assert code == 130, err
    assert "after learning" in err and "holds the finished learning" in err
    assert f"resume with: berry-edge learn --resume {out}" in err
    assert not (out / "report.json").exists()
    code, err = in_process(["learn", "--resume", str(out), "--workers", "1", "--no-progress"])
    assert code == 0 and (out / "report.json").is_file(), err


def test_reproduce_interrupted_counts_the_kept_tasks_and_continues_with_the_same_command(
        monkeypatch, tmp_path, tiny_policy):
    import berry_edge.experiments.reproduce.runner as runner

    real, calls = runner.run_task, []

    def task_then_interrupt(case, map_index):
        calls.append(map_index)
        if len(calls) == 3:
            signal_self()()
        return real(case, map_index)

    monkeypatch.setattr(runner, "run_task", task_then_interrupt)
    out = tmp_path / "paper"
    argv = ["reproduce", "robustness", "--maps", "1", "--episodes", "1", "--workers", "1",
            "--policy", f"c3f2-berry={tiny_policy}", "--policy",
            f"c3f2-classical={tiny_policy}", "--no-progress", "--out", str(out)]
    code, err = in_process(argv)
    assert code == 130, err
    assert "nothing was saved" not in err and "Traceback" not in err
    assert len(list((out / "tasks").glob("*.json"))) == 2
    total = int(err.split("2 of ")[1].split(" tasks")[0])
    assert f"2 of {total} tasks are kept in {out / 'tasks'}" in err, err
    assert f"continue with the same command: berry-edge {' '.join(argv)}" in err
    code, err = in_process(argv)
    assert code == 0, err
    assert len(calls) == 3 + total - 2  # the two kept tasks are not run again
    assert len(list((out / "tasks").glob("*.json"))) == total


def test_tune_vdd_interrupted_says_it_keeps_nothing_and_the_command_again(monkeypatch):
    monkeypatch.setattr("berry_edge.experiments.tune.run_task", signal_self())
    argv = ["tune-vdd", "--chip", "chip2", "--policy", "c3f2-berry", "--dies", "2",
            "--max-missions", "2", "--batch", "1", "--workers", "1"]
    code, err = in_process(argv)
    assert code == 130
    assert "nothing was saved" not in err and "Traceback" not in err
    assert "tune-vdd writes no file, so nothing is kept (0 of 2 dies searched)" in err, err
    assert f"start again with: berry-edge {' '.join(argv)}" in err


def test_any_other_command_interrupted_prints_the_command_again(monkeypatch):
    monkeypatch.setattr("berry_edge.cli.nav.flight_report", signal_self(signal.SIGTERM))
    code, err = in_process(["flight", "--uav", "tello"])
    assert code == 143
    assert "interrupted (SIGTERM); flight keeps nothing of an unfinished run" in err, err
    assert "start again with: berry-edge flight --uav tello" in err
