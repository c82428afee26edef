# The team spec (mrnav_ros.core.spec.TeamSpec). Defaults are the paper's numbers
# (Lin et al., Sec. IV-A); every key is optional and unknown keys are rejected.
team:
  n_robots: 3            # N
  radius: 0.5            # R [m]
  v_max: 0.7             # [m/s]
  n_beams: 30            # one beam every 12 deg, beam 0 along body +x
  lidar_range: 2.0       # [m]
  beam_half_width_deg: 6.0  # each beam = nearest return within +-6 deg (tiles the circle)
  dt: 0.5                # [s]
  arena_size: 10.0       # [m], arena is [0, 10]^2
  arena_walls: true      # boundary is a visible wall
  goal_eps: 0.15         # epsilon_g [m]
  comm_range: 3.5        # d [m]
  connectivity: pairwise # every pair within d (the paper); mst: the team's minimum
                         #   spanning tree within d, i.e. the communication graph connected
  r_e: -0.5
  w_g: 10.0
  w_c: 1.0
  w_f: 10.0
  w_p: 5.0
  r_goal: 10.0
  r_collision: -100.0
