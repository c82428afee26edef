# Random scene distribution (mrnav_ros.core.random_scenes.RandomSceneParams), like the paper's
# Fig. "Random scenarios" (Sec. IV-A: "obstacles of different sizes and shapes are generated
# randomly"; "the positions of the robot team and the goal are randomly initialized").
# Every key is optional (the values below are the code defaults); unknown keys are rejected.
# The "random100" evaluation suite always uses the code defaults, never this file, so editing it
# changes training scenes but not the benchmark.
random_scenes:
  n_obstacles_min: 4        # fewest obstacles per scene
  n_obstacles_max: 10       # most obstacles per scene
  size_min: 0.5             # [m] smallest obstacle size; size = diameter (largest
                            #     vertex-to-vertex distance), independent of rotation
  size_max: 2.5             # [m] largest obstacle size
  coverage_min: 0.08        # smallest fraction of the arena covered by obstacles
  coverage_max: 0.20        # largest fraction of the arena covered by obstacles
  shape_weights:            # relative frequency of each shape (rotated uniformly at random)
    rectangle: 1.0          # convex, aspect 0.25-1
    triangle: 1.0           # convex, vertices on a circle, no angle gap under 45 deg
    convex: 1.0             # convex, 5-8 vertices on an ellipse (axis ratio 0.5-1)
    l_shape: 1.0            # concave L, arm thickness 0.3-0.45 of the size
    groove: 1.0             # concave U (a groove / dead end)
    cross: 1.0              # concave plus sign, arm thickness 0.25-0.45 of the size
    star: 1.0               # concave gear-like star, 5-8 points, inner radius 0.45-0.7
  min_goal_distance: 5.0    # [m] smallest start-centroid-to-goal distance
  blocker_offset: 0.5       # [m] the blocking obstacle (placed first) is centred within this
                            #     distance of the start-goal segment, 30-70 % of the way
  blocker_distance: 0.5     # [m] some obstacle of size >= blocker_size_min must come this
                            #     close to the start-goal segment
  blocker_size_min: 1.0     # [m] smallest size of that blocker (a robot diameter)
  obstacle_gap: 0.2         # [m] smallest distance between two obstacles
  wall_gap: 0.1             # [m] smallest distance between an obstacle and the arena border
  start_clearance: 0.2      # [m] smallest gap between a start robot disc and obstacles/walls
  goal_clearance: 0.3       # [m] the goal is at least R + this from obstacles and walls
  formation_side_min: 1.3   # [m] start formation: a regular N-gon (triangle for N = 3) of side
  formation_side_max: 2.0   # [m]   in [min, max], randomly rotated,
  formation_jitter: 0.1     # [m]   each robot moved by up to this in x and y; pairs stay
                            #       within [2R + 0.05, d - 0.05]
  grid_resolution: 0.1      # [m] cell size of the solvability clearance grid
  path_margin: 0.1          # [m] solvable = all starts and a team placement at the goal are
                            #     joined by cells with clearance >= R + path_margin
                            #     (must be >= grid_resolution / sqrt(2))
  max_attempts: 500         # whole-scene rejection-sampling attempts before giving up
  placement_tries: 40       # placement tries per obstacle within one attempt
