"""Profiled-chip files (`chips/*.yaml`): loading, validation and the voltage conventions.

A chip profile is a statistical model of one SRAM family: its BER curve, the spatial pattern
and polarity of its faulty cells, and the seed from which every die's persistent fault map is
generated (`berry_edge.hw.faultmap`). See chips/README.md for every field.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from berry_edge.errors import BerryError
from berry_edge.filecache import cached_load
from berry_edge.hw import energy
from berry_edge.hw.curve import BerCurve
from berry_edge.resources import resolve
from berry_edge.schema import Section, read_yaml

SCHEMA_VERSION = 1
P_MEANINGS = ("bit_error_rate", "faulty_cell_fraction")
"""What a profile's p(v) is (`berry_edge.hw.curve`); a profile that does not say gives the
faulty-cell fraction, as every profile did before the choice existed."""
CURVE_MODELS = {"probit_quadratic": ("m", "s"), "gaussian_volts": ("mu_volts", "sigma_volts"),
                "table": ()}
PATTERNS = ("random", "column_aligned")
BIT_ORDERS = ("msb_first", "lsb_first")


@dataclass(frozen=True)
class Geometry:
    """Physical organisation: bit b of the die's cell array sits in row b // columns (within
    bank b // (rows * columns); the geometry repeats past banks * rows * columns bits) and in
    column b % columns. Byte a holds cells 8a .. 8a+7, in `bit_order`."""

    banks: int
    rows: int
    columns: int
    word_bits: int
    bit_order: str

    @property
    def cells(self) -> int:
        return self.banks * self.rows * self.columns


@dataclass(frozen=True)
class FrozenMap:
    """Measured fault maps: cell `cell[i]` of die `die[i]` fails at and below
    `critical_vdd_rel[i]`, stuck at `stuck[i]`. A die the map lists uses it instead of the
    model (every cell it does not list is good); the other dies keep the model."""

    cell: np.ndarray
    critical_vdd_rel: np.ndarray
    stuck: np.ndarray
    die: np.ndarray

    @property
    def dies(self) -> frozenset[int]:
        """The dies with a measured map."""
        return frozenset(int(d) for d in np.unique(self.die))

    def faulty_fraction(self, die: int, vdd_rel: float, cells: int) -> float:
        """The measured map's faulty cells of `die` at `vdd_rel` over `cells`."""
        return int(np.count_nonzero((self.die == die) & (vdd_rel <= self.critical_vdd_rel))) / cells


@dataclass(frozen=True)
class Chip:
    """One profiled chip family. Load with `Chip.load(name_or_path)`."""

    name: str
    description: str
    source: str
    vmin_volts: float
    nominal_volts: float
    vdd_range_rel: tuple[float, float]
    geometry: Geometry
    curve: BerCurve
    pattern: str
    column_correlation: float
    p_stuck_at_1: float
    seed: int
    frozen_map: FrozenMap | None = None

    @classmethod
    def load(cls, name_or_path: str | Path) -> Chip:
        """A bundled chip ('chip1', 'chip2') or a path to a profile YAML file."""
        return cached_load(_parse_profile, resolve("chips", name_or_path, ".yaml", "chip"))

    # -- voltages ------------------------------------------------------------------------
    @property
    def nominal_rel(self) -> float:
        return self.nominal_volts / self.vmin_volts

    def to_volts(self, vdd_rel: float) -> float:
        return vdd_rel * self.vmin_volts

    def parse_vdd(self, text: str | float, option: str = "--vdd") -> float:
        """'0.70' (multiples of V_min), '0.49V' (volts) or 'nominal' -> multiples of V_min.

        The result is checked against the profile's valid range; `option` names the
        command-line option it came from in the message.
        """
        return self.check_vdd(parse_vdd(text, self.vmin_volts, self.nominal_volts), option)

    def check_vdd(self, vdd_rel: float, option: str = "--vdd") -> float:
        lo, hi = self.vdd_range_rel
        if not math.isfinite(vdd_rel) or vdd_rel <= 0:
            raise BerryError(f"vdd must be a positive voltage, got {vdd_rel}")
        if not lo - 1e-9 <= vdd_rel <= hi + 1e-9:
            raise BerryError(
                f"vdd {vdd_rel:.4g} Vmin ({self.to_volts(vdd_rel):.4g} V) is outside the "
                f"profiled range of chip {self.name}, {lo:g}..{hi:g} Vmin (its field "
                f"vdd_range_rel): give a {option} in that range")
        return float(vdd_rel)

    # -- the curve and the energy -----------------------------------------------------------
    def ber(self, vdd_rel: float) -> float:
        """The model's bit error rate at `vdd_rel` (multiples of V_min): the rate at which
        random data reads wrong (`berry_edge.hw.curve`)."""
        return float(self.curve.ber(self.check_vdd(vdd_rel)))

    def faulty_fraction(self, vdd_rel: float) -> float:
        """The model's fraction of faulty (stuck) cells at `vdd_rel`."""
        return float(self.curve.faulty_fraction(self.check_vdd(vdd_rel)))

    def with_p_means(self, p_means: str) -> Chip:
        """This chip with its curve read in the other meaning (the ablation's variant)."""
        if p_means not in P_MEANINGS:
            raise BerryError(f"p_means must be one of {', '.join(P_MEANINGS)}, got {p_means!r}")
        return dataclasses.replace(self, curve=dataclasses.replace(self.curve, p_means=p_means))

    def energy_savings(self, vdd_rel: float) -> float:
        """Processing energy savings versus the nominal supply: (V_nom / V)^2."""
        return energy.energy_savings(self.to_volts(vdd_rel), self.nominal_volts)


_VDD_RE = re.compile(r"^\s*([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([vV]?)\s*$")


def parse_vdd(text: str | float, vmin_volts: float = energy.VMIN_VOLTS,
              nominal_volts: float = energy.NOMINAL_VOLTS) -> float:
    """'0.70' -> 0.70 (x V_min); '0.49V' -> 0.49 V / V_min; 'nominal' -> V_nom / V_min."""
    if isinstance(text, int | float):
        value = float(text)
    elif text.strip().lower() == "nominal":
        value = nominal_volts / vmin_volts
    else:
        match = _VDD_RE.match(text)
        if not match:
            raise BerryError(f"cannot read vdd {text!r}: give e.g. 0.70 (x Vmin), 0.49V or "
                             "nominal")
        value = float(match.group(1))
        if match.group(2):
            value /= vmin_volts
    if not math.isfinite(value) or value <= 0:
        raise BerryError(f"vdd must be a positive voltage, got {text!r}")
    return value


# ---- validation -----------------------------------------------------------------------------

def _parse_curve(c: Section, vmin: float, shift: float) -> BerCurve:
    model = c.choice("model", tuple(CURVE_MODELS))
    p_means = c.choice("p_means", P_MEANINGS, default="faulty_cell_fraction")
    c.optional_text("calibration")
    params = {key: c.number(key, lo=0.0, positive=key in ("s", "sigma_volts"))
              for key in CURVE_MODELS[model]}
    xs: tuple[float, ...] = ()
    ps: tuple[float, ...] = ()
    if "table" in c.data or model == "table":
        t = c.section("table", {"vdd_rel", "ber"})
        xs = tuple(t.numbers("vdd_rel", lo=0.0, min_length=2))
        ps = tuple(t.numbers("ber", min_length=2))
        if len(xs) != len(ps):
            t.fail("ber_curve.table", "vdd_rel and ber need the same length")
        if any(x <= 0 for x in xs):
            t.fail("ber_curve.table.vdd_rel", "voltages must be positive")
        if any(not 0.0 < p < 1.0 for p in ps):
            t.fail("ber_curve.table.ber", "every BER must be in (0, 1) (negative or >= 1 found)")
        order = np.argsort(xs)
        sx, sp = np.asarray(xs)[order], np.asarray(ps)[order]
        if np.any(np.diff(sx) <= 0) or np.any(np.diff(sp) >= 0):
            t.fail("ber_curve.table.ber", "the curve must be strictly decreasing in voltage "
                   "(not monotone, or a voltage repeats)")
    return BerCurve(model, params, shift, vmin, xs, ps, p_means)


def _parse_frozen_map(path: Path, top: Section) -> FrozenMap | None:
    name = top.optional_text("frozen_map")
    if name is None:
        return None
    file = (path.parent / name).resolve()
    try:
        with np.load(file, allow_pickle=False) as z:
            cell = z["cell"].astype(np.uint64)
            crit = z["critical_vdd_rel"].astype(np.float64)
            stuck = z["stuck"].astype(np.uint8)
            die = (z["die"] if "die" in z.files else np.zeros(cell.shape, np.int64))
    except (OSError, KeyError, ValueError) as exc:
        top.fail("frozen_map", f"cannot load {file}: {exc}")
    if not (cell.shape == crit.shape == stuck.shape == die.shape) or cell.ndim != 1:
        top.fail("frozen_map", "arrays cell, critical_vdd_rel, stuck (and die) must be 1-D, "
                 "same length")
    if np.any(stuck > 1):
        top.fail("frozen_map", "stuck values must be 0 or 1")
    if not np.issubdtype(die.dtype, np.integer) or np.any(die < 0):
        top.fail("frozen_map", "die values must be integers >= 0")
    die = die.astype(np.int64)
    for array in (cell, crit, stuck, die):
        array.flags.writeable = False  # loaded profiles are shared (`Chip.load` caches them)
    return FrozenMap(cell, crit, stuck, die)


def _parse_profile(path: Path) -> Chip:
    top = Section(path, read_yaml(path), "", {
        "schema", "name", "description", "vmin_volts", "nominal_volts", "vdd_range_rel",
        "geometry", "ber_curve", "shift_sigma", "spatial", "polarity", "seed", "frozen_map"})
    schema = top.integer("schema")
    if schema != SCHEMA_VERSION:
        top.fail("schema", f"unsupported schema {schema} (this version reads {SCHEMA_VERSION})")
    vmin = top.number("vmin_volts", positive=True)
    nominal = top.number("nominal_volts", lo=vmin)
    shift = top.number("shift_sigma", default=0.0)

    g = top.section("geometry", {"banks", "rows", "columns", "word_bits", "bit_order"})
    geometry = Geometry(g.integer("banks", 1), g.integer("rows", 1), g.integer("columns", 1),
                        g.integer("word_bits", 1), g.choice("bit_order", BIT_ORDERS))
    if geometry.word_bits % 8 or geometry.columns % geometry.word_bits:
        g.fail("geometry.word_bits", "must be a multiple of 8 that divides columns")

    curve = _parse_curve(top.section("ber_curve", {
        "model", "p_means", "m", "s", "mu_volts", "sigma_volts", "table", "calibration"}),
        vmin, shift)
    table_span = ((min(curve.table_vdd_rel), max(curve.table_vdd_rel))
                  if curve.model == "table" else None)
    vrange = top.interval("vdd_range_rel", lo=0.0, default=table_span)
    if not vrange[0] < vrange[1] or vrange[0] <= 0:
        top.fail("vdd_range_rel", "must be [low, high] with 0 < low < high")
    if table_span and (vrange[0] < table_span[0] - 1e-9 or vrange[1] > table_span[1] + 1e-9):
        top.fail("vdd_range_rel", "must lie within the table's voltages")

    sp = top.section("spatial", {"pattern", "column_correlation"})
    pattern = sp.choice("pattern", PATTERNS)
    rho = sp.number("column_correlation", lo=0.0, hi=0.99, default=0.0)
    if pattern == "random" and rho:
        sp.fail("spatial.column_correlation", "must be 0 for the random pattern")
    pol = top.section("polarity", {"p_stuck_at_1"})

    return Chip(
        name=top.text("name"), description=top.text("description"), source=str(path),
        vmin_volts=vmin, nominal_volts=nominal, vdd_range_rel=vrange, geometry=geometry,
        curve=curve, pattern=pattern, column_correlation=rho,
        p_stuck_at_1=pol.number("p_stuck_at_1", lo=0.0, hi=1.0),
        seed=top.integer("seed", 0), frozen_map=_parse_frozen_map(path, top),
    )
