# A test world that a tiny network learns in seconds (tests/test_rl_*.py).
schema: 1
name: easy
description: test world, 10 m hall with one low obstacle, goal 4 m away
arena:
  size_m: [10.0, 10.0]      # walled, x by y
  ceiling_m: 5.0
  roof: true                # the camera sees a roof at ceiling_m (indoor)
  altitude_m: [0.3, 4.7]    # the UAV's altitude is kept within these
  uav_radius_m: 0.25
obstacles:
  count: 1
  box_fraction: 0.0         # the rest are cylinders
  radius_m: [0.4, 0.4]
  tall_fraction: 0.0
  tall_height_m: 6.0
  height_m: [0.5, 0.5]
mission:
  start_goal_m: [4.0, 4.0]
  keep_out_m: 1.5           # no obstacle footprint within this of start or goal
  wall_margin_m: 1.0        # start and goal at least this far from the walls
  heading_spread_deg: 90
  start_altitude_m: [1.0, 2.0]
  goal_radius_m: 1.0        # reached when within this horizontally
  max_steps: 25
reward:
  progress: 0.25            # x metres gained toward the goal per 0.4 m leg
  step: -0.01
  goal: 10.0
  collision: -10.0
