# Paper Fig. "Navigation in narrow scenarios" (a) and Fig. "A comparison with an APF-based
# method": two long walls leave one straight passage between the team (left) and the goal
# (right). Schema: see block.yaml.
# Passage: x 3.5-7.0 (3.5 m long), y 4.2-5.8, free width 1.6 m < 2 robot diameters (2.0 m):
# the team must go single file (line formation). The walls reach the arena border, so the
# passage is the only way. An APF team's repulsion from both walls cancels the goal's
# attraction at the entrance.
name: narrow_passageway
obstacles:
  - vertices: [[3.5, 0.0], [7.0, 0.0], [7.0, 4.2], [3.5, 4.2]]     # lower wall
  - vertices: [[3.5, 5.8], [7.0, 5.8], [7.0, 10.0], [3.5, 10.0]]   # upper wall
starts:          # equilateral triangle, side 1.6 m, centroid (1.7, 5.0), apex on the centre line
  - [2.624, 5.0]
  - [1.238, 5.8]
  - [1.238, 4.2]
goal: [8.4, 5.0]  # on the passage's centre line, 1.4 m past its exit; 6.7 m from the start
# Starts for other team sizes (core.scenarios: team_starts), regular N-gons round the three-robot start (N = 2: a pair in a row towards the
# passage; 4: a square of side 1.3 m; 5: a pentagon of side 1.3 m, apex on the centre line; 6: a
# hexagon of side 1.2 m), all at least 0.3 m clear of the walls. Single file through the passage
# (robots at least 2R apart) spans 4 m at N = 5: beyond d = 3.5 m for the paper's pairwise rule,
# within it for the spanning-tree rule (team spec connectivity: mst).
team_starts:
  2: [[2.5, 5.0], [0.9, 5.0]]
  4: [[2.35, 5.65], [1.05, 5.65], [1.05, 4.35], [2.35, 4.35]]
  5: [[2.906, 5.0], [2.142, 6.052], [0.905, 5.65], [0.905, 4.35], [2.142, 3.948]]
  6: [[3.2, 5.0], [2.6, 6.039], [1.4, 6.039], [0.8, 5.0], [1.4, 3.961], [2.6, 3.961]]
