"""`berry-edge flight` (the flight chain at a voltage) and `berry-edge world show`."""

from __future__ import annotations

import argparse
from pathlib import Path

from berry_edge.cli.util import add_group, add_vdd_argument, emit
from berry_edge.constants import REFERENCE_CHIP
from berry_edge.errors import BerryError
from berry_edge.hw.chip import Chip
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.flight import VELOCITY_MODES, Airframe, flight_report
from berry_edge.nav.planner import fly


def register(sub: argparse._SubParsersAction) -> None:
    flight = sub.add_parser(
        "flight", help="the flight-energy chain of a UAV at a voltage",
        description="Compute power -> TDP -> heatsink -> mass -> a_max -> safe velocity -> "
                    "mission time -> energy -> missions per battery, at the paper's 88.4 % "
                    "success rate unless --success-rate gives a measured one. The mission is "
                    "the calibrated reference mission (the mean of the scripted planner's "
                    "flown missions the chain is fitted on); --straight gives a straight "
                    "mission of --distance instead.")
    flight.add_argument("--uav", default="crazyflie",
                        help="bundled airframe (crazyflie, tello) or path to a UAV YAML")
    add_vdd_argument(flight, default="nominal")
    flight.add_argument("--success-rate", type=float, default=None,
                        help="measured success rate, a fraction, for the missions per battery "
                             "(default: the paper's 1 V baseline, 0.884)")
    flight.add_argument("--straight", action="store_true",
                        help="a straight mission flown in 0.4 m legs instead of the reference "
                             "mission (flown missions turn and take longer)")
    flight.add_argument("--distance", type=float, default=None, metavar="M",
                        help="the straight mission's length (with --straight; default: the "
                             "airframe's, 14.89 m)")
    flight.add_argument("--velocity-mode", choices=VELOCITY_MODES, default=None,
                        help="safe-velocity model (default: the airframe's)")
    flight.add_argument("--json", action="store_true", help="print one JSON object")
    flight.set_defaults(func=_flight)

    world_sub = add_group(sub, "world", "navigation worlds")
    show = world_sub.add_parser(
        "show", help="one seeded layout flown by the scripted pilot",
        description="Generate the layout of --seed, fly it with the scripted pilot and report "
                    "the mission; --png draws it top-down with a strip of depth images.")
    show.add_argument("world", help="bundled world (sparse, medium, dense) or path to a YAML")
    show.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    show.add_argument("--uav", default="crazyflie", help="airframe for time and energy")
    add_vdd_argument(show, default="nominal")
    show.add_argument("--png", type=Path, metavar="FILE.png", help="write the picture here")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.set_defaults(func=_world_show)


def _reference_vdd(text: str) -> float:
    """--vdd without a chip: held to the reference chip's range, as every command does."""
    return Chip.load(REFERENCE_CHIP).parse_vdd(text)


def _flight(args: argparse.Namespace) -> int:
    if args.distance is not None and not args.straight:
        raise BerryError("--distance is the length of the straight mission: add --straight")
    distance = args.distance
    if args.straight and distance is None:
        distance = Airframe.load(args.uav).straight_distance_m
    report = flight_report(args.uav, _reference_vdd(args.vdd), args.success_rate, distance,
                           args.velocity_mode)
    rate = f"{100 * report['success_rate']:.4g} %"
    source = ("the paper's 1 V success rate, " + rate if args.success_rate is None
              else "the given success rate, " + rate)
    emit(report, args.json, f"flight chain of {report['uav']} at {report['vdd_rel']:.4g} Vmin "
                            f"({report['vdd_volts']:.3g} V); missions per battery at {source}")
    return 0


def _world_show(args: argparse.Namespace) -> int:
    if args.seed < 0:
        raise BerryError(f"--seed must be >= 0 (episode seeds are non-negative), got {args.seed}")
    env = UavNavEnv(args.world, args.uav, _reference_vdd(args.vdd))
    episode = fly(env, args.seed, keep_depth=args.png is not None)
    layout = env.layout
    report = {"world": env.world.name, "seed": args.seed, "obstacles": len(layout.kind),
              "start": layout.start.round(3).tolist(), "goal": layout.goal.round(3).tolist(),
              "start_goal_m": float(((layout.goal - layout.start) ** 2).sum() ** 0.5),
              "steps": episode.steps, "return": episode.reward, **episode.info}
    if args.png:
        from berry_edge.nav.picture import draw  # matplotlib only when drawing

        draw(layout, episode, f"{env.world.name} seed {args.seed}: scripted pilot "
             f"{'reached the goal' if episode.info['success'] else 'failed'} in "
             f"{episode.steps} steps, {episode.info['flight_distance_m']:.2f} m", args.png)
        report["png"] = str(args.png)
    emit(report, args.json, f"world {env.world.name}: {env.world.description}")
    return 0
