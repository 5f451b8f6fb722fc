"""The physical side: pymunk 2.5D worlds, the depth camera, the Gymnasium env, airframes and
the flight-energy chain.

    import gymnasium as gym
    import berry_edge                          # registers berry_edge/UavNav-v0
    env = gym.make("berry_edge/UavNav-v0", world="medium", uav="crazyflie", vdd=0.77)

    from berry_edge.nav import Airframe, reference_mission
    chain = Airframe.load("crazyflie").chain(0.77)    # vdd in multiples of Vmin; the C3F2
    reference_mission(chain).energy_J                 # the flown reference mission
"""

from berry_edge import ENV_ID
from berry_edge.nav.env import UavNavEnv
from berry_edge.nav.flight import (
    Airframe,
    Chain,
    Compute,
    flight_time,
    fly_leg,
    mission_energy,
    missions,
    reference_mission,
    straight_mission,
)
from berry_edge.nav.world import Layout, World

__all__ = [
    "ENV_ID",
    "Airframe",
    "Chain",
    "Compute",
    "Layout",
    "UavNavEnv",
    "World",
    "flight_time",
    "fly_leg",
    "mission_energy",
    "missions",
    "reference_mission",
    "straight_mission",
]
