# Paper Fig. "Avoid obstacles of different shapes" (c): a groove (U shape, concave) whose
# opening faces the team, with the goal behind its closed end: driving straight at the goal
# leads into the cavity, a dead end. Schema: see block.yaml.
# Outer box x 4.5-7.0, y 3.2-6.8; walls 0.4 m thick; cavity 2.1 m deep, 2.8 m wide (wide
# enough for the whole team to enter, so the trap is real). Around it: 3.2 m free above and
# below.
name: groove
obstacles:
  - vertices:
      - [4.5, 3.2]
      - [7.0, 3.2]
      - [7.0, 6.8]
      - [4.5, 6.8]
      - [4.5, 6.4]
      - [6.6, 6.4]
      - [6.6, 3.6]
      - [4.5, 3.6]
starts:          # equilateral triangle, side 1.6 m, centroid (1.7, 5.0)
  - [2.624, 5.0]
  - [1.238, 5.8]
  - [1.238, 4.2]
goal: [8.5, 5.0]  # 6.8 m from the start centroid, 1.5 m behind the groove's closed end
# Starts for other team sizes (core.scenarios: team_starts), the same as block's (the groove lies where the block does).
team_starts:
  2: [[2.5, 5.0], [0.9, 5.0]]
  4: [[2.35, 5.65], [1.05, 5.65], [1.05, 4.35], [2.35, 4.35]]
  5: [[2.906, 5.0], [2.142, 6.052], [0.905, 5.65], [0.905, 4.35], [2.142, 3.948]]
  6: [[3.126, 5.65], [2.0, 6.3], [0.874, 5.65], [0.874, 4.35], [2.0, 3.7], [3.126, 4.35]]
