# Paper Fig. "Avoid obstacles of different shapes" (b): a gear (an 8-tooth cog, concave
# pockets between the teeth) between the team and the goal. Schema: see block.yaml.
# Tip radius 1.8 m, root radius 1.25 m, centre (5, 5); each tooth spans +-8 deg at the tip and
# +-14 deg at the root, teeth every 45 deg. The pockets (0.8 m wide at the tips) are narrower
# than a robot (1.0 m).
name: gear
obstacles:
  - vertices:
      - [6.213, 4.698]
      - [6.782, 4.749]
      - [6.782, 5.251]
      - [6.213, 5.302]
      - [6.071, 5.644]
      - [6.438, 6.083]
      - [6.083, 6.438]
      - [5.644, 6.071]
      - [5.302, 6.213]
      - [5.251, 6.782]
      - [4.749, 6.782]
      - [4.698, 6.213]
      - [4.356, 6.071]
      - [3.917, 6.438]
      - [3.562, 6.083]
      - [3.929, 5.644]
      - [3.787, 5.302]
      - [3.218, 5.251]
      - [3.218, 4.749]
      - [3.787, 4.698]
      - [3.929, 4.356]
      - [3.562, 3.917]
      - [3.917, 3.562]
      - [4.356, 3.929]
      - [4.698, 3.787]
      - [4.749, 3.218]
      - [5.251, 3.218]
      - [5.302, 3.787]
      - [5.644, 3.929]
      - [6.083, 3.562]
      - [6.438, 3.917]
      - [6.071, 4.356]
starts:          # equilateral triangle, side 1.6 m, centroid (1.5, 5.0)
  - [2.424, 5.0]
  - [1.038, 5.8]
  - [1.038, 4.2]
goal: [8.3, 5.0]  # 6.8 m from the start centroid
# Starts for other team sizes (core.scenarios: team_starts), regular N-gons of side 1.2 m (N = 2: a pair 1.6 m apart; 6: a hexagon of side
# 1.1 m, moved down to clear the gear's teeth), all at least 0.19 m clear of the gear and the walls.
team_starts:
  2: [[1.5, 5.8], [1.5, 4.2]]
  4: [[2.1, 5.6], [0.9, 5.6], [0.9, 4.4], [2.1, 4.4]]
  5: [[1.8, 6.621], [0.829, 5.915], [1.2, 4.774], [2.4, 4.774], [2.771, 5.915]]
  6: [[2.653, 4.35], [1.7, 4.9], [0.747, 4.35], [0.747, 3.25], [1.7, 2.7], [2.653, 3.25]]
