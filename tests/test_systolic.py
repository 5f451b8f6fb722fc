"""Closed-form systolic accounting against hand counts and a brute-force fold simulation."""

from __future__ import annotations

from math import ceil

import pytest
from hypothesis import given
from hypothesis import strategies as st

from berry_edge.hw import energy
from berry_edge.hw.systolic import ArrayConfig, gemm_cost, network_cost
from berry_edge.nn.network import Network
from berry_edge.nn.policies import c3f2


def test_weight_stationary_hand_count():
    g = gemm_cost(100, 40, 50, ArrayConfig(32, 32))
    assert g.macs == 100 * 40 * 50
    assert g.cycles == 2 * 2 * (64 + 32 + 100 - 2)
    assert (g.weight_reads, g.input_reads, g.output_writes) == (2000, 100 * 40 * 2, 100 * 50 * 2)


@given(m=st.integers(1, 300), k=st.integers(1, 300), n=st.integers(1, 300),
       r=st.integers(1, 40), c=st.integers(1, 40))
def test_ws_folds_by_enumeration(m, k, n, r, c):
    # Walk the weight tiles of the array one fold at a time: each fold streams all M rows.
    cycles = weight_reads = 0
    for k0 in range(0, k, r):
        for n0 in range(0, n, c):
            cycles += 2 * r + c + m - 2
            weight_reads += min(r, k - k0) * min(c, n - n0)
    g = gemm_cost(m, k, n, ArrayConfig(r, c))
    assert (g.cycles, g.weight_reads) == (cycles, weight_reads)


@pytest.mark.parametrize("flow", ["is", "os"])
def test_other_dataflows_are_role_swaps(flow):
    ws = gemm_cost(70, 30, 90, ArrayConfig(16, 8))
    other = gemm_cost(70, 30, 90, ArrayConfig(16, 8, flow))
    assert other.macs == ws.macs
    if flow == "is":  # inputs stationary: M and N swap roles
        swapped = gemm_cost(90, 30, 70, ArrayConfig(16, 8))
        assert other.cycles == swapped.cycles
        assert other.input_reads == 70 * 30 and other.weight_reads == 30 * 90 * ceil(70 / 8)
    else:
        assert other.output_writes == 70 * 90
        assert other.cycles == ceil(70 / 16) * ceil(90 / 8) * (32 + 8 + 30 - 2)


def test_bad_array():
    with pytest.raises(ValueError):
        ArrayConfig(0, 4)
    with pytest.raises(ValueError):
        ArrayConfig(4, 4, "rs")


def test_c3f2_energy_scales_with_v_squared():
    net = Network(c3f2())
    cost = network_cost(net.gemm_shapes(batch=1))
    assert cost.macs == 22 * 22 * 25 * 16 + 81 * 144 * 32 + 16 * 288 * 64 + 1028 * 1024 + 1024 * 25
    e_nom = cost.energy_j(1.0)
    assert cost.energy_j(0.7) == pytest.approx(0.49 * e_nom)
    assert cost.latency_s(0.7) > cost.latency_s(1.0) == pytest.approx(
        cost.cycles / energy.NOMINAL_FREQUENCY_HZ)
    assert network_cost(net.gemm_shapes(batch=32)).macs == 32 * cost.macs
