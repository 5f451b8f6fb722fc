"""Profiled-chip files (`chips/*.yaml`): loading, validation and the voltage conventions.

A chip profile is a statistical model of one SRAM family: its BER curve, the spatial pattern
and polarity of its faulty cells, and the seed from which every die's persistent fault map is
generated (`berry_edge.hw.faultmap`). See chips/README.md for every field.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from berry_edge.errors import BerryError
from berry_edge.hw import energy
from berry_edge.hw.curve import BerCurve
from berry_edge.resources import resolve

SCHEMA_VERSION = 1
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
    """A measured fault map for die 0: the listed cells fail at and below their voltage."""

    cell: np.ndarray
    critical_vdd_rel: np.ndarray
    stuck: np.ndarray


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
        path = resolve("chips", name_or_path, ".yaml", "chip")
        return _parse_profile(path)

    # -- voltages ------------------------------------------------------------------------
    @property
    def nominal_rel(self) -> float:
        return self.nominal_volts / self.vmin_volts

    def to_volts(self, vdd_rel: float) -> float:
        return vdd_rel * self.vmin_volts

    def parse_vdd(self, text: str | float) -> float:
        """'0.70' (multiples of V_min), '0.49V' (volts) or 'nominal' -> multiples of V_min.

        The result is checked against the profile's valid range.
        """
        return self.check_vdd(parse_vdd(text, self.vmin_volts, self.nominal_volts))

    def check_vdd(self, vdd_rel: float) -> float:
        lo, hi = self.vdd_range_rel
        if not math.isfinite(vdd_rel) or vdd_rel <= 0:
            raise BerryError(f"vdd must be a positive voltage, got {vdd_rel}")
        if not lo - 1e-9 <= vdd_rel <= hi + 1e-9:
            raise BerryError(
                f"vdd {vdd_rel:.4g} Vmin ({self.to_volts(vdd_rel):.4g} V) is outside chip "
                f"'{self.name}''s profiled range {lo:g}..{hi:g} Vmin (field vdd_range_rel)")
        return float(vdd_rel)

    # -- the curve and the energy -----------------------------------------------------------
    def ber(self, vdd_rel: float) -> float:
        """Fraction of faulty cells at `vdd_rel` (multiples of V_min)."""
        return float(self.curve.ber(self.check_vdd(vdd_rel)))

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
            raise BerryError(f"cannot read vdd '{text}': give e.g. 0.70 (x Vmin), 0.49V or nominal")
        value = float(match.group(1))
        if match.group(2):
            value /= vmin_volts
    if not math.isfinite(value) or value <= 0:
        raise BerryError(f"vdd must be a positive voltage, got '{text}'")
    return value


# ---- validation -----------------------------------------------------------------------------

class _Fields:
    """Typed access to one mapping of a profile, with errors that name the file and field."""

    def __init__(self, path: Path, data: Any, where: str, allowed: set[str]):
        self.path, self.where = path, where
        if not isinstance(data, dict):
            self.fail(where or "top level", "must be a mapping")
        unknown = sorted(set(data) - allowed)
        if unknown:
            self.fail(self.name(unknown[0]), "unknown key")
        self.data = data

    def name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, field: str, problem: str) -> None:
        raise BerryError(f"{self.path}: field '{field}': {problem}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
        if key not in self.data or (self.data[key] is None and default is not ...):
            if default is ...:
                self.fail(self.name(key), "missing")
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
            names = " or ".join(k.__name__ for k in kinds)
            self.fail(self.name(key), f"must be {names}, got {type(value).__name__}")
        return value

    def number(self, key: str, lo: float = -math.inf, hi: float = math.inf,
               default: Any = ..., strict_lo: bool = False) -> float:
        value = self.get(key, float, default)
        if value is default and default is not ...:
            return value
        if not math.isfinite(value) or value < lo or value > hi or (strict_lo and value <= lo):
            bound = f"> {lo:g}" if strict_lo else f"in [{lo:g}, {hi:g}]"
            self.fail(self.name(key), f"must be {bound}, got {value}")
        return value

    def integer(self, key: str, lo: int = 0) -> int:
        value = self.get(key, int)
        if value < lo:
            self.fail(self.name(key), f"must be >= {lo}, got {value}")
        return value

    def choice(self, key: str, options: tuple[str, ...], default: Any = ...) -> str:
        value = self.get(key, str, default)
        if value not in options:
            self.fail(self.name(key), f"must be one of {', '.join(options)}, got '{value}'")
        return value


def _read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise BerryError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise BerryError(f"{path}: malformed YAML{where}") from None


def _parse_curve(path: Path, data: Any, vmin: float, shift: float) -> BerCurve:
    f = _Fields(path, data, "ber_curve", {"model", "p_means", "m", "s", "mu_volts",
                                          "sigma_volts", "table", "calibration"})
    model = f.choice("model", tuple(CURVE_MODELS))
    f.choice("p_means", ("faulty_cell_fraction",), default="faulty_cell_fraction")
    f.get("calibration", str, default="")
    params = {}
    for key in CURVE_MODELS[model]:
        params[key] = f.number(key, lo=0.0, strict_lo=key in ("s", "sigma_volts"))
    xs: tuple[float, ...] = ()
    ps: tuple[float, ...] = ()
    if "table" in f.data or model == "table":
        t = _Fields(path, f.get("table", dict), "ber_curve.table", {"vdd_rel", "ber"})
        raw_x, raw_p = t.get("vdd_rel", list), t.get("ber", list)
        if len(raw_x) != len(raw_p) or len(raw_x) < 2:
            t.fail("ber_curve.table", "vdd_rel and ber need the same length, at least 2")
        for name, seq in (("vdd_rel", raw_x), ("ber", raw_p)):
            if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in seq):
                t.fail(t.name(name), "must be a list of numbers")
        xs, ps = tuple(float(x) for x in raw_x), tuple(float(p) for p in raw_p)
        if any(x <= 0 for x in xs):
            t.fail(t.name("vdd_rel"), "voltages must be positive")
        if any(not 0.0 < p < 1.0 for p in ps):
            t.fail(t.name("ber"), "every BER must be in (0, 1) (negative or >= 1 found)")
        order = np.argsort(xs)
        sx, sp = np.asarray(xs)[order], np.asarray(ps)[order]
        if np.any(np.diff(sx) <= 0) or np.any(np.diff(sp) >= 0):
            t.fail(t.name("ber"), "the curve must be strictly decreasing in voltage "
                   "(not monotone, or a voltage repeats)")
    return BerCurve(model, params, shift, vmin, xs, ps)


def _parse_frozen_map(path: Path, f: _Fields) -> FrozenMap | None:
    name = f.get("frozen_map", str, default=None)
    if name is None:
        return None
    file = (path.parent / name).resolve()
    try:
        with np.load(file, allow_pickle=False) as z:
            cell = z["cell"].astype(np.uint64)
            crit = z["critical_vdd_rel"].astype(np.float64)
            stuck = z["stuck"].astype(np.uint8)
    except (OSError, KeyError, ValueError) as exc:
        f.fail("frozen_map", f"cannot load {file}: {exc}")
    if not (cell.shape == crit.shape == stuck.shape) or cell.ndim != 1:
        f.fail("frozen_map", "arrays cell, critical_vdd_rel and stuck must be 1-D, same length")
    if np.any(stuck > 1):
        f.fail("frozen_map", "stuck values must be 0 or 1")
    return FrozenMap(cell, crit, stuck)


def _parse_profile(path: Path) -> Chip:
    top = {"schema", "name", "description", "vmin_volts", "nominal_volts", "vdd_range_rel",
           "geometry", "ber_curve", "shift_sigma", "spatial", "polarity", "seed", "frozen_map"}
    f = _Fields(path, _read_yaml(path), "", top)
    schema = f.get("schema", int)
    if schema != SCHEMA_VERSION:
        f.fail("schema", f"unsupported schema {schema} (this version reads {SCHEMA_VERSION})")
    vmin = f.number("vmin_volts", lo=0.0, strict_lo=True)
    nominal = f.number("nominal_volts", lo=vmin)
    shift = f.number("shift_sigma", default=0.0)

    g = _Fields(path, f.get("geometry", dict), "geometry",
                {"banks", "rows", "columns", "word_bits", "bit_order"})
    geometry = Geometry(g.integer("banks", 1), g.integer("rows", 1), g.integer("columns", 1),
                        g.integer("word_bits", 1), g.choice("bit_order", BIT_ORDERS))
    if geometry.word_bits % 8 or geometry.columns % geometry.word_bits:
        g.fail("geometry.word_bits", "must be a multiple of 8 that divides columns")

    curve = _parse_curve(path, f.get("ber_curve", dict), vmin, shift)
    default_range = ([min(curve.table_vdd_rel), max(curve.table_vdd_rel)]
                     if curve.model == "table" else ...)
    vrange = f.get("vdd_range_rel", list, default_range)
    if (len(vrange) != 2 or not all(isinstance(x, int | float) for x in vrange)
            or not 0 < vrange[0] < vrange[1]):
        f.fail("vdd_range_rel", "must be [low, high] with 0 < low < high")
    if curve.model == "table" and (vrange[0] < min(curve.table_vdd_rel) - 1e-9
                                   or vrange[1] > max(curve.table_vdd_rel) + 1e-9):
        f.fail("vdd_range_rel", "must lie within the table's voltages")

    s = _Fields(path, f.get("spatial", dict), "spatial", {"pattern", "column_correlation"})
    pattern = s.choice("pattern", PATTERNS)
    rho = s.number("column_correlation", lo=0.0, hi=0.99, default=0.0)
    if pattern == "random" and rho:
        s.fail("spatial.column_correlation", "must be 0 for the random pattern")
    pol = _Fields(path, f.get("polarity", dict), "polarity", {"p_stuck_at_1"})

    return Chip(
        name=f.get("name", str), description=f.get("description", str), source=str(path),
        vmin_volts=vmin, nominal_volts=nominal,
        vdd_range_rel=(float(vrange[0]), float(vrange[1])), geometry=geometry, curve=curve,
        pattern=pattern, column_correlation=rho,
        p_stuck_at_1=pol.number("p_stuck_at_1", lo=0.0, hi=1.0),
        seed=f.integer("seed", 0), frozen_map=_parse_frozen_map(path, f),
    )
