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
