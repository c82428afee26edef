# Parameters of the team monitor (mrnav_ros.nodes.team_monitor): the paper's metrics live from
# the simulator's ground truth; writes <result_dir>/<result_name>.json and .png at the end.
mrnav_team_monitor:
  ros__parameters:
    scenario: narrow_passageway   # must be the simulator's scenario
    team_config: ""               # "" = config/team.yaml
    team: [robot1, robot2, robot3] # the simulator's team, in order (team spec n_robots of them)
    result_dir: out/sim_demo
    result_name: ""               # file stem of the result; "" = the scenario's name
    time_limit: 128.0             # [s simulated] = 256 steps of 0.5 s (the episode horizon)
    progress_period: 5.0          # [s simulated] between progress lines
    wall_timeout: 120.0           # [s wall] give up (exit 3) when no ground truth arrives
    ground_truth_topic: /sim/ground_truth
    sim_status_topic: /sim/status
    centroid_topic: /team/centroid
    exit_on_done: true
