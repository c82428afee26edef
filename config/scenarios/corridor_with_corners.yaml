# Paper Fig. "Navigation in narrow scenarios" (b): a Z-shaped corridor with two corners.
# Schema: see block.yaml.
# The band x 3.0-7.0 is solid except for the corridor, centre line
# (3.0, 2.5) -> (5.0, 2.5) -> (5.0, 7.5) -> (7.0, 7.5), free width 1.6 m everywhere (< 2 robot
# diameters): in along y 1.7-3.3, up along x 4.2-5.8, out along y 6.7-8.3. The team starts in
# the open strip on the left, the goal lies in the open strip on the right.
name: corridor_with_corners
obstacles:
  - vertices:    # upper-left wall (L shape)
      - [3.0, 3.3]
      - [4.2, 3.3]
      - [4.2, 8.3]
      - [7.0, 8.3]
      - [7.0, 10.0]
      - [3.0, 10.0]
  - vertices:    # lower-right wall (L shape)
      - [3.0, 0.0]
      - [7.0, 0.0]
      - [7.0, 6.7]
      - [5.8, 6.7]
      - [5.8, 1.7]
      - [3.0, 1.7]
starts:          # equilateral triangle, side 1.6 m, centroid (1.4, 2.5), apex on the centre line
  - [2.324, 2.5]
  - [0.938, 3.3]
  - [0.938, 1.7]
goal: [8.5, 7.5]  # on the exit's centre line; 8.7 m from the start centroid
# Starts for other team sizes (core.scenarios: team_starts), regular N-gons of side 1.2 m left of the corridor (N = 2: a pair 1.6 m
# apart; 6: two files of three, 1.1 m apart, the only block of six that fits left of the
# corridor), all at least 0.33 m clear of the walls.
team_starts:
  2: [[0.939, 3.154], [1.861, 1.846]]
  4: [[2.294, 2.689], [1.111, 2.894], [0.906, 1.711], [2.089, 1.506]]
  5: [[2.03, 3.466], [0.883, 3.112], [0.865, 1.912], [2.001, 1.525], [2.721, 2.485]]
  6: [[2.1, 2.5], [1.0, 2.5], [2.1, 3.6], [1.0, 3.6], [2.1, 1.4], [1.0, 1.4]]
