"""Closed-form cycle, access and energy accounting of a systolic array (SCALE-Sim style).

Every conv / linear layer is one GEMM with M = output pixels x batch, K = window (C*R*S or
in-features) and N = filters (out-features). On an R x C array:

=========  ==============  ==========================  =========================
dataflow   stationary      folds                       cycles per fold
=========  ==============  ==========================  =========================
ws         weights K x N   ceil(K/R) * ceil(N/C)       2R + C + M - 2
is         inputs  K x M   ceil(K/R) * ceil(M/C)       2R + C + N - 2
os         outputs M x N   ceil(M/R) * ceil(N/C)       R + C + K - 2
=========  ==============  ==========================  =========================

A ws / is fold first preloads its stationary tile (R cycles), then streams; an os fold has
nothing to preload (its outputs start at zero in the PEs), hence one R less. These are
SCALE-Sim v3's counts (tests/data/scalesim_32x32.json; SCALE-Sim reports the index of the
last cycle, one less than the count).

Weight-stationary (the default) reads each weight once per layer call (K*N), each input
ceil(N/C) times (M*K*ceil(N/C)) and writes each output ceil(K/R) times (M*N*ceil(K/R),
the partial sums of the K folds). Energy per inference at vdd:

    E = (V/V_nom)^2 * [ MACs * e_mac + (weight + input reads) * e_sram_read
                        + partial-sum writes * e_accumulator + M*N * e_sram_write ]

with the per-op energies of `berry_edge.hw.energy.OP_ENERGY_PJ`: partial sums live in the
PE-local int32 accumulators, and each finished int8 output is written once to the activation
SRAM. Latency = cycles / f(V) with the alpha-power frequency model.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from math import ceil
from typing import NamedTuple

from berry_edge.hw import energy

DATAFLOWS = ("ws", "is", "os")


@dataclass(frozen=True)
class ArrayConfig:
    """An R x C systolic array and its dataflow."""

    rows: int = 32
    cols: int = 32
    dataflow: str = "ws"

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"array must be at least 1 x 1, got {self.rows} x {self.cols}")
        if self.dataflow not in DATAFLOWS:
            raise ValueError(f"dataflow must be one of {DATAFLOWS}, got {self.dataflow!r}")


DEFAULT_ARRAY = ArrayConfig()
"""32 x 32, weight-stationary."""


@dataclass(frozen=True)
class GemmCost:
    """Counts for one layer call (one GEMM)."""

    name: str
    m: int
    k: int
    n: int
    macs: int
    cycles: int
    weight_reads: int
    input_reads: int
    output_writes: int

    @property
    def sram_accesses(self) -> int:
        """Weight + input reads + final int8 output writes (bytes)."""
        return self.weight_reads + self.input_reads + self.m * self.n

    def energy_nominal_j(self) -> float:
        """Energy of this call at the nominal supply, in joules."""
        e = energy.OP_ENERGY_PJ
        pj = (self.macs * e["mac_int8"]
              + (self.weight_reads + self.input_reads) * e["sram_read_byte"]
              + self.output_writes * e["accumulator_access"]
              + self.m * self.n * e["sram_write_byte"])
        return pj * 1e-12


def gemm_cost(m: int, k: int, n: int, array: ArrayConfig = DEFAULT_ARRAY,
              name: str = "gemm") -> GemmCost:
    """Closed-form counts of an (M x K) @ (K x N) GEMM on `array`."""
    r, c = array.rows, array.cols
    if array.dataflow == "ws":
        folds, per_fold = ceil(k / r) * ceil(n / c), 2 * r + c + m - 2
        wr, ir, ow = k * n, m * k * ceil(n / c), m * n * ceil(k / r)
    elif array.dataflow == "is":
        folds, per_fold = ceil(k / r) * ceil(m / c), 2 * r + c + n - 2
        wr, ir, ow = k * n * ceil(m / c), m * k, m * n * ceil(k / r)
    else:
        folds, per_fold = ceil(m / r) * ceil(n / c), r + c + k - 2
        wr, ir, ow = k * n * ceil(m / r), m * k * ceil(n / c), m * n
    return GemmCost(name, m, k, n, m * k * n, folds * per_fold, wr, ir, ow)


@dataclass(frozen=True)
class NetworkCost:
    """Per-layer and total counts of one forward pass, with energy and latency at a vdd."""

    layers: list[GemmCost] = field(default_factory=list)

    def total(self, attr: str) -> int:
        return int(sum(getattr(g, attr) for g in self.layers))

    @property
    def macs(self) -> int:
        return self.total("macs")

    @property
    def cycles(self) -> int:
        return self.total("cycles")

    @property
    def sram_accesses(self) -> int:
        return self.total("sram_accesses")

    def energy_j(self, vdd_volts: float = energy.NOMINAL_VOLTS,
                 nominal_volts: float = energy.NOMINAL_VOLTS) -> float:
        """Energy of the pass at `vdd_volts`: (V/V_nom)^2 x the nominal energy."""
        scale = energy.energy_scale(vdd_volts, nominal_volts)
        return scale * sum(g.energy_nominal_j() for g in self.layers)

    def latency_s(self, vdd_volts: float = energy.NOMINAL_VOLTS) -> float:
        """Cycles / f(V): the compute latency of the pass (no host or DRAM time)."""
        return self.cycles / energy.frequency_hz(vdd_volts)


class GemmShape(NamedTuple):
    """One layer call as a GEMM: (M x K) @ (K x N), named for reports ("<index>:<kind>")."""

    name: str
    m: int
    k: int
    n: int


def network_cost(gemms: Iterable[GemmShape], array: ArrayConfig = DEFAULT_ARRAY
                 ) -> NetworkCost:
    """Counts of one forward pass made of `gemms` (e.g. `Network.gemm_shapes(batch)`)."""
    return NetworkCost([gemm_cost(g.m, g.k, g.n, array, name=g.name) for g in gemms])
