"""A real Dask cluster of separate processes on 127.0.0.1 (`dask scheduler`, `dask worker
--nthreads 1`): the same rows and files as local runs, data files given by relative paths
that exist only where the client runs, a lost scheduler in one line and a re-run that
resumes, and a worker without berry-edge refused in one line."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import EASY_WORLD

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-c",
       "import sys; from berry_edge.cli import main; sys.exit(main(sys.argv[1:]))"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(pythonpath: Path = ROOT) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(pythonpath)}


class Cluster:
    """A scheduler and `workers` worker processes on loopback, each at the lowest priority;
    `stop` ends every process it started."""

    def __init__(self, cwd: Path, port: int | None = None):
        self.cwd, self.port = cwd, port or _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []

    def _spawn(self, args: list[str], env: dict[str, str]) -> subprocess.Popen:
        proc = subprocess.Popen(["nice", "-n", "19", sys.executable, "-m", "dask", *args],
                                cwd=self.cwd, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        self.procs.append(proc)
        return proc

    def start(self, workers: int = 2, worker_path: Path = ROOT) -> "Cluster":
        self.scheduler = self._spawn(["scheduler", "--host", "127.0.0.1", "--port",
                                      str(self.port), "--dashboard-address", "127.0.0.1:0"],
                                     _env())
        for _ in range(workers):
            self.add_worker(worker_path)
        from distributed import Client

        with Client(self.address, timeout="60s") as client:
            client.wait_for_workers(workers, timeout=120)
        return self

    def add_worker(self, pythonpath: Path = ROOT) -> None:
        self.workers.append(self._spawn(
            ["worker", self.address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
             "--dashboard-address", "127.0.0.1:0"], _env(pythonpath)))

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.procs.clear()
        self.workers.clear()


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture
def inputs(tiny_policy, tmp_path) -> Path:
    """A directory holding the policy and the world under relative names (the cwd of the
    client only, never of the workers)."""
    work = tmp_path / "client"
    work.mkdir()
    shutil.copy(tiny_policy, work / "mine.npz")
    shutil.copy(EASY_WORLD, work / "world.yaml")
    return work


def _run(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["nice", "-n", "19", *CLI, *args], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def _error_lines(stderr: str) -> list[str]:
    """stderr without the progress bars."""
    return [line for line in stderr.replace("\r", "\n").splitlines()
            if line.strip() and "|" not in line]


EVALUATE = ["evaluate", "--policy", "mine.npz", "--ber", "0.02", "--maps", "4", "--episodes",
            "2", "--world", "world.yaml", "--json"]
LEARN = ["learn", "--chip", "chip2", "--vdd", "0.66", "--from", "mine.npz", "--baseline",
         "mine.npz", "--world", "world.yaml", "--steps", "600", "--episodes", "4", "--set",
         "learning_starts=300", "--dies", "2", "--no-progress"]


@pytest.mark.slow
def test_evaluate_and_learn_dies_on_a_cluster_give_the_local_files(cluster, inputs):
    cluster.start()
    for out, where in (("local", ["--workers", "1"]), ("dask", ["--scheduler",
                                                                cluster.address])):
        done = _run([*EVALUATE, *where, "--out", f"{out}.csv"], inputs)
        assert done.returncode == 0, done.stderr
        done = _run([*LEARN, *where, "--out", f"learn-{out}"], inputs)
        assert done.returncode == 0, done.stderr
    assert (inputs / "dask.csv").read_bytes() == (inputs / "local.csv").read_bytes()
    local, dask = inputs / "learn-local", inputs / "learn-dask"
    names = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(dask).as_posix() for p in dask.rglob("*")
                           if p.is_file())
    for name in names:  # the wall times differ between any two runs, local ones too
        a, b = (d / name for d in (local, dask))
        if name.endswith("report.json"):
            assert _without_wall_time(a) == _without_wall_time(b), name
        elif name.endswith("state.npz"):
            with np.load(a) as x, np.load(b) as y:
                assert x.files == y.files
                for key in x.files:
                    if key != "progress":
                        assert np.array_equal(x[key], y[key]), (name, key)
        elif name != "learning.png":  # the dies' plot: drawn from the files compared here
            assert a.read_bytes() == b.read_bytes(), name


TUNE = ["tune-vdd", "--chip", "chip2", "--policy", "mine.npz", "--world", "world.yaml",
        "--dies", "3", "--high", "0.8", "--batch", "2", "--max-missions", "4", "--json"]


@pytest.mark.slow
def test_tune_vdd_dies_as_cluster_tasks_give_the_local_reports(cluster, inputs):
    cluster.start()
    local = _run([*TUNE, "--workers", "1"], inputs)
    assert local.returncode == 0, local.stderr
    dask = _run([*TUNE, "--scheduler", cluster.address], inputs)
    assert dask.returncode == 0, dask.stderr
    assert dask.stdout == local.stdout
    assert [r["die"] for r in json.loads(dask.stdout)["dies"]] == [0, 1, 2]


def _without_wall_time(path: Path) -> dict:
    report = json.loads(path.read_text())
    report.pop("learning_wall_time_s", None)
    for die in report.get("dies", []):
        die.pop("learning_wall_time_s")
    return report


@pytest.mark.slow
def test_a_lost_scheduler_is_one_line_and_the_same_command_resumes(cluster, inputs):
    cluster.start()
    sweep = [*SWEEP, "--scheduler", cluster.address]
    run = _started(sweep, inputs, tasks=5)
    cluster.scheduler.send_signal(signal.SIGKILL)
    _, stderr = run.communicate(timeout=120)
    assert run.returncode == 2
    lines = _error_lines(stderr)
    assert len(lines) == 2, stderr
    assert lines[0].startswith(f"berry-edge: error: lost the Dask scheduler {cluster.address}")
    assert lines[1] == f"continue with: berry-edge {' '.join(sweep)}"
    kept = len(list((inputs / "sweep").glob("tasks/*.json")))
    assert 5 <= kept < 180

    cluster.stop()
    cluster.start()
    again = _run(sweep, inputs)
    assert again.returncode == 0, again.stderr
    _assert_the_local_sweep(inputs)


SWEEP = ["sweep", "robustness", "--policies", "mine.npz", "--maps", "10", "--world",
         "world.yaml", "--out", "sweep"]


def _started(args: list[str], cwd: Path, tasks: int) -> subprocess.Popen:
    """A sweep started in the background, once it has `tasks` task files."""
    run = subprocess.Popen(["nice", "-n", "19", *CLI, *args], cwd=cwd, env=_env(),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while (time.time() < deadline and run.poll() is None
           and len(list((cwd / "sweep").glob("tasks/*.json"))) < tasks):
        time.sleep(0.05)
    return run


def _assert_the_local_sweep(cwd: Path) -> None:
    local = _run([*SWEEP[:-1], "local", "--workers", "1"], cwd)
    assert local.returncode == 0, local.stderr
    for name in ("summary.csv", "table.md"):
        assert (cwd / "sweep" / name).read_bytes() == (cwd / "local" / name).read_bytes()
    for task in (cwd / "local" / "tasks").iterdir():
        assert (cwd / "sweep" / "tasks" / task.name).read_bytes() == task.read_bytes()


@pytest.mark.slow
def test_a_worker_killed_mid_run_moves_its_tasks_to_the_others(cluster, inputs):
    cluster.start()
    sweep = [*SWEEP, "--scheduler", cluster.address]
    run = _started(sweep, inputs, tasks=5)
    cluster.workers[0].send_signal(signal.SIGKILL)
    _, stderr = run.communicate(timeout=600)
    assert run.returncode == 0, stderr
    assert len(list((inputs / "sweep").glob("tasks/*.json"))) == 180
    _assert_the_local_sweep(inputs)


@pytest.mark.slow
def test_a_worker_without_berry_edge_is_refused_in_one_line(cluster, inputs, tmp_path):
    fake = tmp_path / "elsewhere"
    (fake / "berry_edge").mkdir(parents=True)
    (fake / "berry_edge" / "__init__.py").write_text(
        'raise ImportError("berry-edge is not installed here")\n')
    cluster.start(workers=1)
    cluster.add_worker(fake)
    from distributed import Client

    with Client(cluster.address, timeout="60s") as client:
        client.wait_for_workers(2, timeout=120)
        bare = next(w for w, path in client.run(lambda: sys.path).items()
                    if str(fake) in path)
    # refused, never a hang (it used to wait forever); the timeout only allows for a loaded
    # machine starting Python at the lowest priority
    done = _run([*EVALUATE, "--scheduler", cluster.address], inputs, timeout=300)
    assert done.returncode == 2
    lines = _error_lines(done.stderr)
    assert len(lines) == 2, done.stderr
    assert f"{bare}: no berry-edge (ImportError: berry-edge is not installed here)" in lines[0]
    assert "1 of 3 Dask processes" in lines[0]
    assert lines[1].startswith("continue with: berry-edge evaluate")


def test_tasks_carry_the_files_they_name_by_path_not_bundled_names(inputs, tmp_path,
                                                                    monkeypatch):
    from berry_edge.accelerator import DeviceSpec
    from berry_edge.experiments import backends
    from berry_edge.experiments.evaluate import Case
    from berry_edge.resources import resolve, shipped_files

    monkeypatch.chdir(inputs)
    case = Case(policy="mine.npz", device=DeviceSpec("chip2", 0.7),
                world=str(inputs / "world.yaml"))
    files = backends.shipment([(case, 0), (case, 1)])
    assert sorted(files) == sorted(["mine.npz", str(inputs / "world.yaml")])
    monkeypatch.setattr(backends, "SHIPPED_DIR", tmp_path / "worker")
    monkeypatch.chdir(tmp_path)  # the worker's cwd: no mine.npz there
    local = backends._unpack(files)
    with shipped_files(local):
        policy = resolve("policies", "mine.npz", ".npz", "policy")
        assert policy.read_bytes() == (inputs / "mine.npz").read_bytes()
        assert policy.is_relative_to(tmp_path / "worker")
        assert resolve("chips", "chip2", ".yaml", "chip").name == "chip2.yaml"
    assert backends._unpack(files) == local, "one directory per content"


def test_a_scheduler_without_workers_is_one_error_not_a_hang(monkeypatch):
    import distributed

    from berry_edge.errors import ClusterError
    from berry_edge.experiments import backends

    monkeypatch.setattr(backends, "WORKERLESS_S", 1.0)
    with distributed.LocalCluster(n_workers=0, dashboard_address=None,
                                  scheduler_kwargs={"host": "127.0.0.1"}) as empty:
        with pytest.raises(ClusterError, match="no Dask worker joined the scheduler"):
            list(backends.run_dask(max, [(1, 2)], empty.scheduler_address))


@pytest.mark.slow
def test_reproduce_with_its_learning_runs_on_a_cluster_gives_the_local_tables(
        cluster, tiny_policy, tmp_path):
    from test_reproduce import TINY_BUDGET, _tiny_policies

    from berry_edge.experiments.reproduce import reproduce

    cluster.start()
    for out, where in (("local", {"workers": 1}), ("dask", {"scheduler": cluster.address})):
        reproduce(["robustness", "on-device"], TINY_BUDGET, tmp_path / out,
                  policies=_tiny_policies(tiny_policy), progress=False, **where)
    learned = list((tmp_path / "dask" / "runs").glob("learn-*/report.json"))
    assert learned, "the learning runs' files came back from the cluster"
    for table, name in (("robustness", "missions.csv"), ("robustness", "comparison.csv"),
                        ("on-device", "comparison.csv"), ("on-device", "dies.csv")):
        assert ((tmp_path / "dask" / table / name).read_bytes()
                == (tmp_path / "local" / table / name).read_bytes()), (table, name)
