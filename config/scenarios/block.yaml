# Paper Fig. "Avoid obstacles of different shapes" (a): a convex block between the team and
# the goal. Schema (mrnav_ros/core/scenarios.py): name, obstacles: [{vertices: [[x, y], ...]}],
# starts: N x [x, y], goal: [x, y] (the team centroid's goal), optional headings [rad]
# (omitted: random at every reset). Arena [0, 10]^2 m, R = 0.5 m, team of 3.
name: block
obstacles:
  - vertices: [[4.2, 3.5], [5.8, 3.5], [5.8, 6.5], [4.2, 6.5]]   # 1.6 m x 3.0 m
starts:          # equilateral triangle, side 1.6 m, centroid (1.7, 5.0), one vertex to the goal
  - [2.624, 5.0]
  - [1.238, 5.8]
  - [1.238, 4.2]
goal: [8.3, 5.0]  # 6.6 m from the start centroid
# Starts for other team sizes (core.scenarios: team_starts), regular N-gons round the three-robot start (N = 2: a pair in a row towards the goal;
# 4: a square of side 1.3 m; 5: a pentagon of side 1.3 m; 6: a hexagon of side 1.3 m), all at
# least 0.37 m clear of the block and the walls.
team_starts:
  2: [[2.5, 5.0], [0.9, 5.0]]
  4: [[2.35, 5.65], [1.05, 5.65], [1.05, 4.35], [2.35, 4.35]]
  5: [[2.906, 5.0], [2.142, 6.052], [0.905, 5.65], [0.905, 4.35], [2.142, 3.948]]
  6: [[3.126, 5.65], [2.0, 6.3], [0.874, 5.65], [0.874, 4.35], [2.0, 3.7], [3.126, 4.35]]
