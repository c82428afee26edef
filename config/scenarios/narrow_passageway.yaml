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
