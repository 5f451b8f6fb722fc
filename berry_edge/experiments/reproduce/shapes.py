"""Shape checks: the comparisons the paper argues from, beyond its printed cells (robust BER
ratio, BERRY - classical at each p, retention, the lowest robust voltage, the voltage of the
flight-energy minimum, where missions fall below 1 V, the on-device gain from 4k to 6k steps).

Each check is a `Comparison` like a paper number's (same verdict rule, paired intervals from
the table's resampler), with the paper's value derived from its own table; `SHAPES[table]`
gives a table's checks (`report` writes them apart from the paper numbers, in shapes.csv).
`robust_ber` and `robust_ber_estimate` take plain arrays, so any success-vs-p curve can use
them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from berry_edge.constants import ROBUST_FRACTION
from berry_edge.experiments.reproduce.stats import (
    LEARNING,
    MODEL,
    Cause,
    Comparison,
    binomial_error,
    by_factor,
    modelled,
    not_run,
    on_grid,
    sampled,
    scaled_error,
)
from berry_edge.experiments.reproduce.tables import (
    OPERATING_VDD,
    SCHEMES,
    SWEEP_VDD,
    UAV_FILES,
    UAV_MODELS,
    Results,
    RobustVoltage,
    chip_rows,
    dies_resampler,
    nominal,
    on_device_values,
    robust_voltage_cause,
    robustness_bers,
    world_policies,
)
from berry_edge.nav.flight import Airframe
from berry_edge.reference import paper_table
from berry_edge.stats import percentile_interval

SHAPE = "shape"
"""The section of every shape check."""


def robust_ber(p_grid: np.ndarray, success: np.ndarray, fraction: float = ROBUST_FRACTION
               ) -> np.ndarray:
    """The robust BER of success-vs-p curves: the p where the success rate falls below
    `fraction` of its error-free rate, interpolated linearly in log p between the last grid
    point that keeps it and the first that does not.

    `p_grid` (P,): increasing bit-error rates with p_grid[0] == 0 (the error-free point);
    `success` (..., P): success rates on that grid (any unit; e.g. one row per bootstrap
    resample). Returns (...): the robust BER in `p_grid`'s unit, censored at the grid's ends:
    p_grid[1] (an upper bound) where the first p > 0 already falls below, p_grid[-1] (a lower
    bound) where no grid point does; NaN where the error-free rate is NaN.
    """
    p = np.asarray(p_grid, dtype=float)
    s = np.asarray(success, dtype=float)
    if p.ndim != 1 or len(p) < 2 or p[0] != 0 or np.any(np.diff(p) <= 0):
        raise ValueError("p_grid must increase from 0 with at least one p > 0")
    if s.shape[-1] != len(p):
        raise ValueError(f"success has {s.shape[-1]} points per curve, p_grid {len(p)}")
    threshold = fraction * s[..., :1]
    falls = s[..., 1:] < threshold
    first = np.argmax(falls, axis=-1) + 1  # grid index of the first point below
    above = np.take_along_axis(s, first[..., None] - 1, axis=-1)[..., 0]
    below = np.take_along_axis(s, first[..., None], axis=-1)[..., 0]
    last_kept = p[np.maximum(first - 1, 1)]  # p = 0 has no log: first == 1 is censored
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (above - threshold[..., 0]) / (above - below)
        log_p = np.log(last_kept) + t * (np.log(p[first]) - np.log(last_kept))
    value = np.where(first == 1, p[1], np.exp(log_p))
    value = np.where(falls.any(axis=-1), value, p[-1])
    return np.where(np.isnan(s[..., 0]), np.nan, value)


def robust_ber_estimate(p_grid: np.ndarray, success: np.ndarray, boot: np.ndarray,
                        fraction: float = ROBUST_FRACTION) -> tuple[float, float, float]:
    """(point, low, high) of the robust BER (`robust_ber`): the point from `success` (P,),
    the 95 % percentile interval from `boot` (B, P), one success curve per bootstrap resample
    (e.g. `Results.resampler`'s index sets)."""
    point = float(robust_ber(p_grid, success, fraction))
    return (point, *percentile_interval(robust_ber(p_grid, boot, fraction)))


def _paper_rates(scheme: str) -> np.ndarray:
    ref = next(r for r in paper_table("success_rate_vs_ber") if r["scheme"] == scheme)
    return np.array([float(v) for c, v in ref.items() if c != "scheme"])


def _curve(res: Results, scheme: str) -> Callable[[np.ndarray], np.ndarray]:
    """idx (B, maps) -> the scheme's success curve (B, P) in % on the robustness grid."""
    missions = [res.missions[f"{scheme} p={p:g}"] for p in robustness_bers()]
    return lambda idx: 100 * np.stack([m.success_rate(idx) for m in missions], axis=-1)


LEARNED = Cause(LEARNING, "the learned policies' robustness to bit errors differs")


def shapes_robustness(res: Results) -> list[Comparison]:
    """Robust BER of each scheme and their ratio (log-interpolated, bootstrap over maps),
    BERRY - classical at each p (paired), and each scheme's retention at 1 %."""
    grid = np.array(robustness_bers())
    paper = {s: _paper_rates(s) for s in SCHEMES}
    ready = all(f"{s} p={p:g}" in res.missions for s in SCHEMES for p in grid)
    checks = []

    def add(quantity: str, paper_value: float, fn, paper_error=None, **kw) -> None:
        text = f"{paper_value:.4g}"
        if not ready:
            checks.append(not_run(SHAPE, quantity, text, res.missing_note(*SCHEMES.values())))
            return
        est = res.estimate(fn)
        error = paper_error if paper_error is not None else scaled_error(
            est, res.missions_per_case)
        checks.append(sampled(SHAPE, quantity, text, est, cause=LEARNED, paper_error=error,
                              **kw))

    curves = {s: _curve(res, s) for s in SCHEMES} if ready else {}
    for scheme in SCHEMES:
        add(f"robust BER % of {scheme} (success >= 85 % of its error-free rate)",
            100 * float(robust_ber(grid, paper[scheme])),
            lambda idx, s=scheme: 100 * robust_ber(grid, curves[s](idx)),
            resolution=by_factor(), method="log-interpolated on the p grid, bootstrap over maps")
    add("robust BER ratio berry / classical_dqn x",
        float(robust_ber(grid, paper["berry"]) / robust_ber(grid, paper["classical_dqn"])),
        lambda idx: robust_ber(grid, curves["berry"](idx))
        / robust_ber(grid, curves["classical_dqn"](idx)),
        resolution=by_factor(), method="paired bootstrap over maps")
    for i, p in enumerate(grid):
        add(f"berry - classical_dqn success points at p = {100 * p:g} %",
            float(paper["berry"][i] - paper["classical_dqn"][i]),
            lambda idx, i=i: curves["berry"](idx)[..., i] - curves["classical_dqn"](idx)[..., i],
            paper_error=binomial_error(paper["berry"][i], paper["classical_dqn"][i]),
            method="paired bootstrap over maps")
    for scheme in SCHEMES:
        add(f"{scheme} retention % at p = 1 % (of its error-free rate)",
            float(100 * paper[scheme][-1] / paper[scheme][0]),
            lambda idx, s=scheme: 100 * curves[s](idx)[..., -1] / curves[s](idx)[..., 0],
            method="paired bootstrap over maps")
    return checks


def shapes_chips(res: Results) -> list[Comparison]:
    """BERRY's success drop from the lower-BER to the higher-BER voltage on each chip, and
    chip 2 - chip 1 at each voltage (paired: the same maps and missions)."""
    by_chip: dict[str, list[tuple[float, str]]] = {}
    for ref, _, key in chip_rows():
        if key in res.missions:
            by_chip.setdefault(ref["chip"], []).append((float(ref["success_rate_percent"]),
                                                        key))
    checks = []
    pairs = [(f"{chip} success drop points, higher-BER minus lower-BER voltage", rows[1],
              rows[0]) for chip, rows in by_chip.items()]
    if len(by_chip) == 2:
        pairs += [(f"chip2 - chip1 success points at voltage {i + 1}", by_chip["chip2"][i],
                   by_chip["chip1"][i]) for i in range(2)]
    for quantity, (pa, ka), (pb, kb) in pairs:
        est = res.estimate(lambda idx, a=ka, b=kb: 100 * (
            res.missions[a].success_rate(idx) - res.missions[b].success_rate(idx)))
        checks.append(sampled(SHAPE, quantity, f"{pa - pb:.4g}", est, cause=LEARNED,
                              paper_error=binomial_error(pa, pb),
                              method="paired bootstrap over maps"))
    if not checks:
        checks.append(not_run(SHAPE, "chip success drop points", "0",
                              res.missing_note("c3f2-berry")))
    return checks


def _grid_value(pick: np.ndarray) -> np.ndarray:
    grid = np.array(SWEEP_VDD)
    return np.where(pick >= 0, grid[np.maximum(pick, 0)], np.nan)


def shapes_voltage(res: Results) -> list[Comparison]:
    """The lowest robust voltage (the paper's 1-point criterion on chip 1), the voltage of
    BERRY's flight-energy minimum, and the highest voltage, scanning down, whose missions per
    battery fall below the classical policy's at 1 V (the paper's reference), all on the
    sweep's grid."""
    refs = paper_table("voltage_sweep")[1:]
    medium = next(r for r in paper_table("environments") if r["environment"] == "medium_indoor")
    energy = np.array([float(r["flight_energy_J"]) for r in refs])
    change = np.array([float(r["missions_change_percent"]) for r in refs])
    paper = (float(medium["lowest_robust_vdd_rel"]), SWEEP_VDD[int(np.argmin(energy))],
             SWEEP_VDD[int(np.argmax(change < 0))])
    quantities = ("lowest robust vdd (x Vmin), within 1 point of BERRY at 1 V",
                  "vdd of BERRY's flight-energy minimum (x Vmin)",
                  "highest vdd whose missions per battery fall below classical at 1 V "
                  "(x Vmin)")
    if "berry@nominal" not in res.missions:
        note = res.missing_note("c3f2-classical", "c3f2-berry")
        return [not_run(SHAPE, q, f"{v:.4g}", note) for q, v in zip(quantities, paper,
                                                                     strict=True)]
    crit = RobustVoltage(res, "")

    def energy_min(idx: np.ndarray) -> np.ndarray:
        stacked = np.stack([m.flight_energy(idx) for m in crit.berry])
        stacked = np.where(np.isnan(stacked), np.inf, stacked)
        return _grid_value(np.where(np.isinf(stacked).all(axis=0), -1,
                                    np.argmin(stacked, axis=0)))

    def missions_below(idx: np.ndarray) -> np.ndarray:
        below = np.stack([m.missions(idx) for m in crit.berry]) < crit.classical.missions(idx)
        return _grid_value(np.where(below.any(axis=0), np.argmax(below, axis=0), -1))

    causes = (robust_voltage_cause(crit),
              Cause(MODEL, "the flight chain's voltage response: the frequency law's textbook "
                           "V_th and alpha hold mission time flat below 0.86 Vmin"),
              Cause(LEARNING, "BERRY's success (hence missions) falls at another voltage"))
    checks = []
    for quantity, value, fn, cause in zip(quantities, paper, (crit.vdd, energy_min,
                                                               missions_below), causes,
                                          strict=True):
        est = res.estimate(fn)
        checks.append(sampled(SHAPE, quantity, f"{value:.4g}", est, cause=cause,
                              paper_error=scaled_error(est, res.missions_per_case),
                              resolution=on_grid(SWEEP_VDD),
                              method="paired bootstrap over maps, on the sweep's grid"))
    return checks


def shapes_environments(res: Results) -> list[Comparison]:
    """The ordering of the worlds' lowest robust voltages: dense - medium and medium - sparse
    (the same resampled map indices in every world)."""
    paper = {r["environment"].split("_")[0]: float(r["lowest_robust_vdd_rel"])
             for r in paper_table("environments")}
    checks = []
    for high, low in (("dense", "medium"), ("medium", "sparse")):
        quantity = f"lowest robust vdd, {high} - {low} (x Vmin)"
        text = f"{paper[high] - paper[low]:.4g}"
        if not all(f"{w} berry@nominal" in res.missions for w in (high, low)):
            checks.append(not_run(SHAPE, quantity, text, res.missing_note(
                *world_policies(high), *world_policies(low))))
            continue
        a, b = RobustVoltage(res, f"{high} "), RobustVoltage(res, f"{low} ")
        est = res.estimate(lambda idx, a=a, b=b: a.vdd(idx) - b.vdd(idx))
        checks.append(sampled(SHAPE, quantity, text, est, cause=robust_voltage_cause(a),
                              paper_error=scaled_error(est, res.missions_per_case),
                              method="paired bootstrap over maps"))
    return checks


def shapes_uavs_models(res: Results) -> list[Comparison]:
    """BERRY's flight-energy reduction at 0.77 Vmin (against classical at 1 V, the paper's
    definition) between airframes and models: Tello C3F2 - Crazyflie C3F2 and Tello C5F4 -
    Tello C3F2 (paired: the same maps and missions)."""
    paper = {(r["uav"], r["policy"]): float(r["flight_energy_reduction_percent"])
             for r in paper_table("uavs_models")}

    def reduction(uav: str, model: str) -> Callable[[np.ndarray], np.ndarray]:
        b = res.missions[f"{uav} {model} berry@{OPERATING_VDD:g}"]
        c = res.missions[f"{uav} {model} classical@nominal"]
        return lambda idx: 100 * (1 - b.flight_energy(idx) / c.flight_energy(idx))

    checks = []
    for (a, b), cause in (
            ((("dji_tello", "C3F2"), ("crazyflie", "C3F2")),
             Cause(MODEL, "the Tello's chain: thrust-to-weight 1.10 at 1 V, so the lighter "
                          "heatsink speeds it up (16.4 % on the planner, held out)")),
            ((("dji_tello", "C5F4"), ("dji_tello", "C3F2")),
             Cause(MODEL, "compute power and latency are per airframe, not per network"))):
        quantity = f"flight energy reduction points, {' '.join(a)} - {' '.join(b)}"
        text = f"{paper[a] - paper[b]:.4g}"
        if not all(f"{u} {m} classical@nominal" in res.missions for u, m in (a, b)):
            checks.append(not_run(SHAPE, quantity, text,
                                  res.missing_note(*UAV_MODELS[a], *UAV_MODELS[b])))
            continue
        fa, fb = reduction(*a), reduction(*b)
        est = res.estimate(lambda idx, fa=fa, fb=fb: fa(idx) - fb(idx))
        checks.append(sampled(SHAPE, quantity, text, est, cause=cause,
                              paper_error=scaled_error(est, res.missions_per_case),
                              method="paired bootstrap over maps"))
    return checks


def shapes_on_device(res: Results) -> list[Comparison]:
    """The on-device gain in success from 4,000 to 6,000 steps at each voltage, and
    on-device (6,000 steps) - offline at 0.70 Vmin (paired over dies)."""
    refs = {(r["mode"], r["learning_steps"], r["vdd_rel"]): r for r in paper_table("on_device")}
    pairs = [(f"on-device success gain points, 6000 - 4000 steps @{v}",
              refs[("on_device_berry", "6000", v)], refs[("on_device_berry", "4000", v)])
             for v in ("0.77", "0.70")]
    pairs.append(("on-device (6000 steps) - offline success points @0.70",
                  refs[("on_device_berry", "6000", "0.70")],
                  refs[("offline_berry", "0", "0.70")]))
    checks = []
    for quantity, a, b in pairs:
        pa, pb = float(a["success_rate_percent"]), float(b["success_rate_percent"])
        if not res.learned:
            checks.append(not_run(SHAPE, quantity, f"{pa - pb:.4g}",
                                  res.missing_note("c3f2-classical", "c3f2-berry")))
            continue
        va = on_device_values(res, a, "success_rate_percent")
        vb = on_device_values(res, b, "success_rate_percent")
        est = dies_resampler(res).estimate(lambda idx, d=va - vb: d[idx].mean(axis=1))
        checks.append(sampled(SHAPE, quantity, f"{pa - pb:.4g}", est,
                              cause=Cause(LEARNING, "the on-device learner's gain differs"),
                              paper_error=binomial_error(pa, pb),
                              method="paired bootstrap over dies"))
    return checks


def shapes_flight_chain(res: Results) -> list[Comparison]:
    """The Tello's compute share, C5F4 - C3F2 at 1 V (the deeper network costs more)."""
    paper = {r["policy"]: float(r["compute_power_percent"]) for r in paper_table("uavs_models")
             if r["uav"] == "dji_tello"}
    share = Airframe.load(UAV_FILES["dji_tello"]).chain(nominal()).compute_share
    return [modelled(SHAPE, "Tello compute share points, C5F4 - C3F2 at 1 V",
                     f"{paper['C5F4'] - paper['C3F2']:.4g}", 100 * (share - share), 0.1,
                     cause=Cause(MODEL, "compute power and latency are per airframe, not per "
                                        "network: the C5F4 gets the C3F2's"))]


SHAPES: dict[str, Callable[[Results], list[Comparison]]] = {
    "robustness": shapes_robustness, "chips": shapes_chips, "voltage": shapes_voltage,
    "environments": shapes_environments, "uavs-models": shapes_uavs_models,
    "on-device": shapes_on_device, "flight-chain": shapes_flight_chain}
