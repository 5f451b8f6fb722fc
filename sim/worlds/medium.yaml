# Medium (indoor) world: the task of docs/training-notes.md (World and task) that a C3F2 DQN
# learned to 91-95% success in the feasibility study.
# Each episode seed draws a new layout from these distributions (berry_edge/nav/world.py).
schema: 1
name: medium
description: indoor hall, 25 cylinders covering about 10% of the floor
arena:
  size_m: [20.0, 20.0]      # walled, x by y
  ceiling_m: 5.0
  roof: true                # the camera sees a roof at ceiling_m (indoor)
  altitude_m: [0.3, 4.7]    # the UAV's altitude is kept within these
  uav_radius_m: 0.25
obstacles:
  count: 25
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
