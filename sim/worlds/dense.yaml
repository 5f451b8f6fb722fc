# Dense (indoor) world: the medium task (docs/training-notes.md, World and task), 40 obstacles.
# Each episode seed draws a new layout from these distributions (berry_edge/nav/world.py).
schema: 1
name: dense
description: cluttered indoor hall, 40 cylinders
arena:
  size_m: [20.0, 20.0]      # walled, x by y
  ceiling_m: 5.0
  roof: true                # the camera sees a roof at ceiling_m (indoor)
  altitude_m: [0.3, 4.7]    # the UAV's altitude is kept within these
  uav_radius_m: 0.25
obstacles:
  count: 40
  box_fraction: 0.0         # the rest are cylinders
  radius_m: [0.4, 1.0]      # cylinder radius; a box's half sizes are drawn from the same range
  tall_fraction: 0.5        # taller than the ceiling: cannot be overflown
  tall_height_m: 6.0
  height_m: [1.0, 3.5]      # the others (can be overflown)
mission:
  start_goal_m: [15.0, 15.0]  # paper's baseline flight is 14.89 m
  keep_out_m: 1.5           # no obstacle footprint within this of start or goal
  wall_margin_m: 1.0        # start and goal at least this far from the walls
  heading_spread_deg: 45    # initial heading within this of the goal bearing
  start_altitude_m: [1.0, 2.0]
  goal_radius_m: 1.0        # reached when within this horizontally
  max_steps: 100            # then truncated (about 36 legs needed)
reward:
  progress: 0.25            # x metres gained toward the goal per 0.4 m leg
  step: -0.01
  goal: 10.0
  collision: -10.0
