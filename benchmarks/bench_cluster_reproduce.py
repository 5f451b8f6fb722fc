"""`berry-edge reproduce all --quick` on a 2-worker Dask cluster on this machine against
the local `--workers 2` run: the wall-time ratio, and their outputs byte for byte.

    python benchmarks/bench_cluster_reproduce.py [--workers 2] [--repeats 1] [--keep DIR]

Each repeat runs the command locally, then on a loopback cluster started for it (a
scheduler and `--workers` worker processes, `--nthreads 1`, all on 127.0.0.1): both from
cold processes, the local pool's workers and the cluster's alike, each into an empty
directory of its own under the same relative name, so their commands (which the reports
quote) are the same. Timed: the client command, start to exit. The cluster's start-up is
not (a cluster outlives a run).

Then every file of the two output directories is compared byte for byte, but for the
fields that hold a run's wall time (`WALL_TIME_FIELDS`): the outputs must be identical
otherwise. Prints each run's wall time, the ratio cluster / local, and the files that
differ (none, if the backends agree).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from distributed import Client

COMMAND = ["reproduce", "all", "--quick", "--no-progress", "--out", "paper"]
WALL_TIME_FIELDS = ("wall_time_s", "learning_wall_time_s", "finished_utc")
"""JSON keys and CSV columns that hold when or how long a run ran."""
WALL_TIME_LINE = "Wall time: "
"""The line of the reports' index that states the run's wall time."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackCluster:
    """A `dask scheduler` and `workers` `dask worker --nthreads 1` processes on 127.0.0.1,
    ended (each process it started, by its handle) when the block leaves."""

    def __init__(self, workers: int) -> None:
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.workers, self.procs = workers, []

    def _spawn(self, *args: str) -> None:
        self.procs.append(subprocess.Popen([sys.executable, "-m", "dask", *args],
                                           stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL))

    def __enter__(self) -> LoopbackCluster:
        port = self.address.rsplit(":", 1)[1]
        self._spawn("scheduler", "--host", "127.0.0.1", "--port", port,
                    "--dashboard-address", "127.0.0.1:0")
        for _ in range(self.workers):
            self._spawn("worker", self.address, "--nthreads", "1", "--host", "127.0.0.1",
                        "--dashboard-address", "127.0.0.1:0")
        with Client(self.address, timeout="120s") as client:
            client.wait_for_workers(self.workers, timeout=300)
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in self.procs:
            proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def run(cwd: Path, *where: str) -> float:
    """The wall time of `berry-edge COMMAND *where` run in `cwd` (its output: cwd/paper)."""
    cwd.mkdir(parents=True)
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "berry_edge.cli", *COMMAND, *where], cwd=cwd,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        sys.exit(f"{' '.join(COMMAND)} {' '.join(where)} failed:\n{done.stderr}")
    return seconds


def _drop_wall_times(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_wall_times(v) for k, v in value.items() if k not in WALL_TIME_FIELDS}
    if isinstance(value, list):
        return [_drop_wall_times(v) for v in value]
    return value


def comparable(path: Path) -> bytes:
    """A file's bytes without its wall-time fields."""
    data = path.read_bytes()
    if path.suffix == ".json":
        return json.dumps(_drop_wall_times(json.loads(data)), sort_keys=True).encode()
    if path.suffix == ".csv":
        rows = list(csv.reader(io.StringIO(data.decode())))
        keep = [i for i, name in enumerate(rows[0] if rows else []) if name not in
                WALL_TIME_FIELDS]
        return "\n".join(",".join(row[i] for i in keep) for row in rows).encode()
    if path.suffix == ".md":
        return b"\n".join(line for line in data.splitlines()
                          if not line.startswith(WALL_TIME_LINE.encode()))
    return data


def differing(a: Path, b: Path) -> list[str]:
    """The files of `a` and `b` (by path inside them) that are missing from one or differ
    beyond their wall-time fields."""
    names = {p.relative_to(root).as_posix() for root in (a, b) for p in root.rglob("*")
             if p.is_file()}
    return sorted(n for n in names if not ((a / n).is_file() and (b / n).is_file()
                                           and comparable(a / n) == comparable(b / n)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--keep", type=Path, help="keep the output directories here")
    args = parser.parse_args()
    # the workers and the commands import this checkout, as the client does
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")])
    root = Path(tempfile.mkdtemp(prefix="bench-cluster-")) if args.keep is None else args.keep
    try:
        for r in range(args.repeats):
            local = run(root / f"local-{r}", "--workers", str(args.workers))
            with LoopbackCluster(args.workers) as cluster:
                dask = run(root / f"dask-{r}", "--scheduler", cluster.address)
            diff = differing(root / f"local-{r}" / "paper", root / f"dask-{r}" / "paper")
            print(f"repeat {r + 1}: local --workers {args.workers} {local:.1f} s, cluster of "
                  f"{args.workers} workers {dask:.1f} s: {dask / local:.3f}x; "
                  + (f"{len(diff)} files differ: {', '.join(diff)}" if diff
                     else "outputs identical but for wall times"))
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
