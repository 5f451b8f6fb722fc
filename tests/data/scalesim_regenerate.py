"""Regenerate scalesim_32x32.json: SCALE-Sim's cycle and SRAM access counts for every distinct
conv / linear GEMM of C3F2 and C5F4 (batch 1) on a 32 x 32 array, ws / is / os dataflows.

SCALE-Sim is not a dependency of berry-edge or of its tests; run this in a separate
virtualenv (see README.md beside this file):

    python tests/data/scalesim_regenerate.py
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np

from berry_edge.nn.network import Network
from berry_edge.nn.policies import c3f2, c5f4

OUT = Path(__file__).resolve().parent / "scalesim_32x32.json"
DATAFLOWS = ("ws", "is", "os")
# SRAMs large enough that no layer stalls; CALC: SCALE-Sim sizes the DRAM bandwidth itself.
CONFIG = """\
[general]
run_name = berry_edge_{dataflow}

[architecture_presets]
ArrayHeight: 32
ArrayWidth: 32
IfmapSramSzkB: 4096
FilterSramSzkB: 4096
OfmapSramSzkB: 4096
IfmapOffset: 0
FilterOffset: 10000000
OfmapOffset: 20000000
Bandwidth: 10
Dataflow: {dataflow}
MemoryBanks: 1
ReadRequestBuffer: 512
WriteRequestBuffer: 512

[layout]
IfmapCustomLayout: False
IfmapSRAMBankBandwidth: 10
IfmapSRAMBankNum: 10
IfmapSRAMBankPort: 2
FilterCustomLayout: False
FilterSRAMBankBandwidth: 10
FilterSRAMBankNum: 10
FilterSRAMBankPort: 2

[sparsity]
SparsitySupport: false

[run_presets]
InterfaceBandwidth: CALC
UseRamulatorTrace: False
"""
LAYOUT = "Layer,\n"  # header only: no custom layout (the config turns it off)
COMMAND = ("python -m scalesim.scale -c scale_{dataflow}.cfg -t topology.csv -l layout.csv "
           "-i gemm -p out")


def distinct_layers() -> list[dict]:
    """One entry per distinct (M, K, N), with the layers of both networks that have it."""
    layers: dict[tuple[int, int, int], dict] = {}
    for arch in (c3f2, c5f4):
        net = Network(arch())
        for name, m, k, n in net.gemm_shapes(batch=1):
            entry = layers.setdefault((m, k, n), {"name": f"L{len(layers)}", "m": m, "k": k,
                                                   "n": n, "layers": []})
            entry["layers"].append(f"{net.arch['name']}:{name}")
    return list(layers.values())


def report(path: Path) -> list[dict[str, str]]:
    """A SCALE-Sim report CSV as rows keyed by its (stripped) column names."""
    with path.open() as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0] if h.strip()]
    return [dict(zip(header, (v.strip() for v in row), strict=False)) for row in rows[1:]]


def run(dataflow: str, topology: str, work: Path) -> list[dict]:
    (work / f"scale_{dataflow}.cfg").write_text(CONFIG.format(dataflow=dataflow))
    (work / "topology.csv").write_text(topology)
    (work / "layout.csv").write_text(LAYOUT)
    argv = COMMAND.format(dataflow=dataflow).split()
    subprocess.run([sys.executable, *argv[1:]], cwd=work, check=True,
                   stdout=subprocess.DEVNULL)
    out = work / "out" / f"berry_edge_{dataflow}"
    compute, access = report(out / "COMPUTE_REPORT.csv"), report(out / "DETAILED_ACCESS_REPORT.csv")
    rows = []
    for layer, (c, a) in enumerate(zip(compute, access, strict=True)):
        traces = {name: np.loadtxt(out / f"layer{layer}" / f"{name}_SRAM_TRACE.csv",
                                   delimiter=",", ndmin=2)
                  for name in ("IFMAP", "FILTER", "OFMAP")}
        rows.append({
            "total_cycles": int(c["Total Cycles"]), "stall_cycles": int(c["Stall Cycles"]),
            "ifmap_sram_reads": int(a["SRAM IFMAP Reads"]),
            "filter_sram_reads": int(a["SRAM Filter Reads"]),
            "ofmap_sram_writes": int(a["SRAM OFMAP Writes"]),
            # from the SRAM traces: one row per cycle (column 0 is the cycle), then one
            # address per port, -1 where the port is idle
            "trace_cycles": len(traces["OFMAP"]),
            **{f"{name.lower()}_trace_{'writes' if name == 'OFMAP' else 'reads'}":
               int(np.count_nonzero(t[:, 1:] >= 0)) for name, t in traces.items()},
        })
    return rows


def main() -> None:
    layers = distinct_layers()
    # SCALE-Sim's GEMM topology: "Layer, M, N, K," (ifmap M x K, filter K x N).
    topology = "Layer, M, N, K,\n" + "".join(
        f"{g['name']}, {g['m']}, {g['n']}, {g['k']},\n" for g in layers)
    with tempfile.TemporaryDirectory() as tmp:
        results = {df: run(df, topology, Path(tmp)) for df in DATAFLOWS}
    fixture = {
        "generator": "tests/data/scalesim_regenerate.py",
        "scalesim_version": version("scalesim"),
        "numpy_version": version("numpy"),
        "command": COMMAND,
        "configs": {df: CONFIG.format(dataflow=df) for df in DATAFLOWS},
        "topology_csv": topology,
        "layout_csv": LAYOUT,
        "layers": layers,
        "results": results,
    }
    OUT.write_text(json.dumps(fixture, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
