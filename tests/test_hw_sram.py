"""The SRAM fault semantics (persistent, nested fault maps; stuck cells on read and write),
bit by bit, and the fault-map kernel's twin."""

import dataclasses
import itertools
import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from berry_edge.hw.chip import Chip
from berry_edge.hw.faultmap import fault_map, fault_map_reference
from berry_edge.hw.sram import SRAM, apply_stuck_nb, apply_stuck_reference

CHIP1, CHIP2 = Chip.load("chip1"), Chip.load("chip2")
ODD_GEOMETRY = dataclasses.replace(  # columns of a byte span two rows, banks end mid-byte
    CHIP2, frozen_map=None, geometry=dataclasses.replace(
        CHIP2.geometry, rows=5, columns=12, bit_order="lsb_first"))


def bits(a: np.ndarray) -> np.ndarray:
    return np.unpackbits(np.asarray(a, dtype=np.uint8))


@settings(max_examples=25, deadline=None)
@given(chip=st.sampled_from([CHIP1, CHIP2, ODD_GEOMETRY]), die=st.integers(0, 1000),
       first=st.integers(0, 3_000_000), n=st.integers(0, 3000), vdd=st.floats(0.6, 0.9))
def test_fault_map_kernel_equals_numpy_twin(chip, die, first, n, vdd):
    got, ref = fault_map(chip, die, vdd, first, n), fault_map_reference(chip, die, vdd, first, n)
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])


def test_apply_stuck_kernel_equals_numpy_twin():
    rng = np.random.default_rng(1)
    src, mask, stuck = (rng.integers(0, 256, 10_001, dtype=np.uint8) for _ in range(3))
    stuck &= mask
    dst = np.empty_like(src)
    apply_stuck_nb(dst, src, mask, stuck)
    assert np.array_equal(dst, apply_stuck_reference(src, mask, stuck))


@pytest.mark.parametrize("chip", [CHIP1, CHIP2], ids=["chip1", "chip2"])
def test_nested_across_voltages_and_same_stuck_values(chip):
    masks, stucks = zip(*(fault_map(chip, 4, v, 0, 200_000) for v in (0.80, 0.74, 0.70, 0.64)),
                        strict=True)
    for hi, lo in itertools.pairwise(masks):
        assert np.all(hi & ~lo == 0), "a cell faulty at a higher voltage must stay faulty"
        assert bits(lo).sum() > bits(hi).sum()
    for s_hi, m_hi, s_lo in zip(stucks, masks, stucks[1:], strict=False):
        assert np.array_equal(s_hi & m_hi, s_lo & m_hi), "stuck value changed with voltage"


def test_persistent_across_instances_and_reads():
    a = SRAM(50_000, chip=CHIP1, vdd=0.68, die=3)
    b = SRAM(50_000, chip=CHIP1, vdd=0.68, die=3)
    assert np.array_equal(a.faulty_mask(0, a.size), b.faulty_mask(0, b.size))
    data = np.random.default_rng(0).integers(0, 256, a.size, dtype=np.uint8)
    a.write(0, data)
    b.write(0, data)
    first = a.read(0, a.size)
    assert np.array_equal(first, a.read(0, a.size))
    assert np.array_equal(first, b.read(0, b.size))


def test_dies_and_origins_differ_and_origin_is_a_window():
    m = [SRAM(20_000, chip=CHIP1, vdd=0.66, die=d).faulty_mask(0, 20_000) for d in (0, 1)]
    assert not np.array_equal(*m)
    whole = SRAM(30_000, chip=CHIP2, vdd=0.66, die=2)
    window = SRAM(10_000, chip=CHIP2, vdd=0.66, die=2, origin=20_000)
    assert np.array_equal(whole.faulty_mask(20_000, 10_000), window.faulty_mask(0, 10_000))


def _reference_write(old_bits, new_bits, faulty, stuck):
    """One cell at a time: a faulty cell keeps its stuck value, a healthy one takes the data."""
    out = old_bits.copy()
    for i in range(new_bits.size):
        out[i] = stuck[i] if faulty[i] else new_bits[i]
    return out


@settings(max_examples=20, deadline=None)
@given(die=st.integers(0, 50), addr=st.integers(0, 1500), data=st.binary(min_size=1, max_size=500),
       vdd=st.floats(0.6, 0.75), chip=st.sampled_from([CHIP1, CHIP2]))
def test_stuck_at_semantics_bit_by_bit(die, addr, data, vdd, chip):
    sram = SRAM(2048, chip=chip, vdd=vdd, die=die)
    n = len(data)
    if addr + n > sram.size:
        addr = sram.size - n
    before = bits(sram.read(addr, n))
    faulty, stuck = bits(sram.faulty_mask(addr, n)), bits(sram.stuck_values(addr, n))
    sram.write(addr, data)
    expected = _reference_write(before, bits(np.frombuffer(data, np.uint8)), faulty, stuck)
    assert np.array_equal(bits(sram.read(addr, n)), expected)
    # the writes to faulty cells are lost: those bits read their stuck value whatever was written
    sram.write(addr, bytes(255 - b for b in data))
    assert np.array_equal(bits(sram.read(addr, n))[faulty == 1], stuck[faulty == 1])


def test_lowering_adds_faults_at_once_and_raising_restores_nothing():
    sram = SRAM(100_000, chip=CHIP1, vdd=0.80, die=5)
    data = np.random.default_rng(3).integers(0, 256, sram.size, dtype=np.uint8)
    sram.write(0, data)
    high = sram.faulty_mask(0, sram.size)
    sram.vdd = 0.64
    low, stuck = sram.faulty_mask(0, sram.size), sram.stuck_values(0, sram.size)
    new = low & ~high
    assert bits(new).sum() > 1000
    now = sram.read(0, sram.size)
    assert np.array_equal(now & new, stuck & new), "newly faulty cells take their stuck value"
    assert np.array_equal(now & ~low, data & ~low), "healthy cells keep their data"
    sram.vdd = 0.80
    assert np.array_equal(sram.faulty_mask(0, sram.size), high)
    assert np.array_equal(sram.read(0, sram.size), now), "raising vdd restores nothing"
    sram.write(0, data)
    assert np.array_equal(sram.read(0, sram.size) & ~high, data & ~high), "rewrite restores"


def test_fault_free_sram_and_negligible_ber_change_nothing():
    data = np.random.default_rng(4).integers(-128, 128, 65_536).astype(np.int8)
    for sram in (SRAM(data.size), SRAM(data.size, chip=CHIP1, vdd=1.4, die=0)):
        sram.write(0, data)
        assert np.array_equal(sram.read(0, data.size).view(np.int8), data)
        assert sram.faulty_cells == 0


@pytest.mark.parametrize("chip", [CHIP1, CHIP2], ids=["chip1", "chip2"])
@pytest.mark.parametrize("vdd", [0.66, 0.70, 0.74])
def test_empirical_ber_within_binomial_interval(chip, vdd):
    size = 2**21  # 16.8 Mbit: the chip's whole geometry
    sram = SRAM(size, chip=chip, vdd=vdd, die=11)
    n, p = 8 * size, chip.faulty_fraction(vdd)
    # column-aligned faults are correlated within a column: widen by the design effect
    # 1 + (m - 1) * rho_cells, with m = rows per column in one bank and rho_cells measured below
    sigma = math.sqrt(n * p * (1 - p))
    if chip.pattern == "column_aligned":
        sigma *= math.sqrt(1 + (chip.geometry.rows - 1) * _within_column_correlation(chip, p))
    assert abs(sram.faulty_cells - n * p) < 4.5 * sigma


def _within_column_correlation(chip, p, samples=200_000):
    """Correlation of two cells' fault indicators in one column, by Monte Carlo on the copula."""
    rng = np.random.default_rng(0)
    rho = chip.column_correlation
    zc = rng.standard_normal(samples)
    t = np.quantile(rng.standard_normal(2_000_000), p)
    a = math.sqrt(rho) * zc + math.sqrt(1 - rho) * rng.standard_normal(samples) < t
    b = math.sqrt(rho) * zc + math.sqrt(1 - rho) * rng.standard_normal(samples) < t
    return np.corrcoef(a, b)[0, 1]


def _column_rates(chip):
    sram = SRAM(2**20, chip=chip, vdd=0.70, die=1)
    g = chip.geometry
    mask = bits(sram.faulty_mask(0, sram.size)).reshape(-1, g.columns)
    stuck = bits(sram.stuck_values(0, sram.size)).reshape(-1, g.columns)
    return mask.mean(axis=0), stuck.sum() / mask.sum(), mask.shape[0]


def test_chip2_faults_concentrate_in_columns_and_stick_at_1():
    rates, ones, rows = _column_rates(CHIP2)
    p = rates.mean()
    binomial_var = p * (1 - p) / rows
    assert rates.var() > 20 * binomial_var, "chip 2's faults must cluster in columns"
    top = np.sort(rates)[::-1]
    assert top[: len(top) // 10].sum() > 0.3 * rates.sum(), "10% of columns hold >30% of faults"
    assert ones > 0.85


def test_chip1_is_spatially_random_and_unbiased():
    rates, ones, rows = _column_rates(CHIP1)
    p = rates.mean()
    assert rates.var() < 1.5 * p * (1 - p) / rows
    assert ones == pytest.approx(0.5, abs=0.01)


def test_frozen_map_replaces_die_0(tmp_path):
    cells = np.array([0, 9, 17, 1000], dtype=np.uint64)
    np.savez(tmp_path / "map.npz", cell=cells, critical_vdd_rel=np.array([0.9, 0.7, 0.7, 0.65]),
             stuck=np.array([1, 0, 1, 1], dtype=np.uint8))
    profile = yaml.safe_load(open(CHIP1.source))
    profile["frozen_map"] = "map.npz"
    (tmp_path / "measured.yaml").write_text(yaml.safe_dump(profile))
    chip = Chip.load(tmp_path / "measured.yaml")
    sram = SRAM(200, chip=chip, vdd=0.70, die=0)
    faulty = np.flatnonzero(bits(sram.faulty_mask(0, 200)))
    assert faulty.tolist() == [0, 9, 17]  # msb-first: cell 8a+j is bit j of the byte's unpack
    sram.write(0, np.zeros(200, np.uint8))
    assert np.flatnonzero(bits(sram.read(0, 200))).tolist() == [0, 17]
    assert not np.array_equal(fault_map(chip, 1, 0.6, 0, 200)[0], sram.faulty_mask(0, 200))


def _phi(x: np.ndarray) -> np.ndarray:
    return 0.5 * np.vectorize(math.erfc)(-x / math.sqrt(2.0))


def faulty_count_sd(chip: Chip, vdd: float, cells: int) -> float:
    """Standard deviation of the number of faulty cells among `cells` (whole columns from
    cell 0) under the chip's model. Random pattern: Binomial(cells, p). Column-aligned: a sum
    of independent columns of `rows` cells, column j Binomial(rows, p_j) with
    p_j = Phi((Phi^-1(p) - sqrt(rho) z_j) / sqrt(1 - rho)), z_j ~ N(0, 1), so
    Var = columns x (rows E[p_j (1 - p_j)] + rows^2 Var[p_j]) (Gauss-Hermite over z_j)."""
    p = chip.faulty_fraction(vdd)
    if chip.pattern == "random":
        return math.sqrt(cells * p * (1 - p))
    rows, rho = chip.geometry.rows, chip.column_correlation
    z, w = np.polynomial.hermite_e.hermegauss(200)
    w = w / w.sum()
    p_j = _phi((chip.curve.fault_z(vdd) - math.sqrt(rho) * z) / math.sqrt(1 - rho))
    assert float(w @ p_j) == pytest.approx(p, rel=1e-9)  # the marginal is the chip's curve
    var_column = rows * float(w @ (p_j * (1 - p_j))) + rows**2 * float(w @ p_j**2 - p**2)
    return math.sqrt(cells // rows * var_column)


@pytest.mark.parametrize("chip", [CHIP1, CHIP2], ids=["chip1", "chip2"])
def test_large_sram_is_cheap(chip):
    """A 50 Mbit SRAM holds the model's number of faulty cells within 5 standard deviations:
    0.45 % for chip 1 (binomial), 8.8 % for chip 2, whose column clustering makes the count
    14x more spread than a binomial one (1.8 % against 0.13 %)."""
    sram = SRAM(6 * 2**20, chip=chip, vdd=0.70, die=7)  # 50 Mbit
    cells, mean = 8 * sram.size, 8 * sram.size * chip.faulty_fraction(0.70)
    sd = faulty_count_sd(chip, 0.70, cells)
    assert 5 * sd < 0.2 * mean
    assert abs(sram.faulty_cells - mean) < 5 * sd, (sram.faulty_cells, mean, sd)


def test_bad_access_and_types():
    sram = SRAM(16)
    with pytest.raises(IndexError):
        sram.read(10, 10)
    with pytest.raises(TypeError):
        sram.write(0, np.zeros(2, np.float32))


def test_measured_maps_for_any_die_replace_only_those_dies(tmp_path):
    cells = np.array([0, 9, 17, 5, 40], dtype=np.uint64)
    np.savez(tmp_path / "map.npz", cell=cells, die=np.array([3, 3, 3, 5, 5]),
             critical_vdd_rel=np.array([0.9, 0.7, 0.65, 0.8, 0.8]),
             stuck=np.array([1, 0, 1, 1, 0], dtype=np.uint8))
    profile = yaml.safe_load(open(CHIP1.source))
    profile["frozen_map"] = "map.npz"
    (tmp_path / "measured.yaml").write_text(yaml.safe_dump(profile))
    chip = Chip.load(tmp_path / "measured.yaml")
    assert chip.frozen_map.dies == {3, 5}
    assert np.flatnonzero(bits(fault_map(chip, 3, 0.70, 0, 200)[0])).tolist() == [0, 9]
    assert np.flatnonzero(bits(fault_map(chip, 5, 0.70, 0, 200)[0])).tolist() == [5, 40]
    model = dataclasses.replace(chip, frozen_map=None)  # die 0 is not listed: the model
    for a, b in zip(fault_map(chip, 0, 0.70, 0, 200), fault_map(model, 0, 0.70, 0, 200),
                    strict=True):
        np.testing.assert_array_equal(a, b)


def test_chip_show_reports_a_measured_die_s_own_ber(tmp_path):
    from berry_edge.hw.report import chip_report

    np.savez(tmp_path / "map.npz", cell=np.array([0, 9, 17], dtype=np.uint64),
             die=np.array([2, 2, 2]), critical_vdd_rel=np.array([0.9, 0.7, 0.65]),
             stuck=np.array([1, 0, 1], dtype=np.uint8))
    profile = yaml.safe_load(open(CHIP1.source))
    profile["frozen_map"] = "map.npz"
    (tmp_path / "measured.yaml").write_text(yaml.safe_dump(profile))
    chip = Chip.load(tmp_path / "measured.yaml")
    measured = chip_report(chip, 0.70, die=2, nbytes=64)
    assert measured["ber_source"] == "measured map"
    assert measured["ber"] == 1 / chip.geometry.cells  # half its 2 faulty cells
    assert measured["model_ber"] == chip.ber(0.70) != measured["ber"]
    assert chip_report(chip, 0.70, die=1, nbytes=64)["ber_source"] == "model"


def test_a_measured_map_with_a_negative_die_is_one_error(tmp_path):
    from berry_edge.errors import BerryError

    np.savez(tmp_path / "map.npz", cell=np.array([0], dtype=np.uint64), die=np.array([-1]),
             critical_vdd_rel=np.array([0.9]), stuck=np.array([1], dtype=np.uint8))
    profile = yaml.safe_load(open(CHIP1.source))
    profile["frozen_map"] = "map.npz"
    (tmp_path / "measured.yaml").write_text(yaml.safe_dump(profile))
    with pytest.raises(BerryError, match="die values"):
        Chip.load(tmp_path / "measured.yaml")
