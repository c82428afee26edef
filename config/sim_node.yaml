# Parameters of the sim-in-the-loop node (mrnav_ros.nodes.sim_node): the three holonomic UGVs
# of the paper behind the real robots' ROS interfaces, stepping the batched world with B = 1.
#   python -m mrnav_ros.nodes.sim_node --ros-args --params-file config/sim_node.yaml \
#       -p scenario:=narrow_passageway
mrnav_sim:
  ros__parameters:
    scenario: narrow_passageway   # a name in config/scenarios/ or a path to a scenario YAML
    team_config: ""               # "" = config/team.yaml
    team: [robot1, robot2, robot3] # 2 to 6 names; team_config's n_robots must match
    seed: 0                       # headings (when the scenario leaves them free) and noise
    real_time_factor: 1.0         # simulated seconds per wall second
    physics_dt: 0.05              # [s] integration step (the rates below are multiples of it)
    cmd_timeout: 1.0              # [s] a cmd_vel older than this counts as zero
    cmd_vel_stamped: false        # must match the policy nodes' cmd_vel_stamped
    # The RPLIDAR A2 as rplidar_ros publishes it (angle compensation on): 720 beams at 10 Hz
    # in the 4 kHz mode, 1080 in Sensitivity mode; angle_min -pi (some firmware: -3.1241).
    scan_rate: 10.0
    scan_count: 720
    scan_angle_min: -3.141592653589793
    scan_range_min: 0.15
    scan_range_max: 12.0
    scan_noise_std: 0.0           # [m] Gaussian noise on returns
    scan_reliability: reliable    # reliable (the driver's QoS) or best_effort
    lidar_mount_yaw: 0.0          # [rad] yaw of the laser frame in base_link (policy node: same)
    laser_frame: laser
    mocap_rate: 10.0              # [Hz] vrpn_mocap-like PoseStamped, best effort (real: 100)
    mocap_noise_std: 0.0          # [m]
    odom_rate: 10.0               # [Hz]
    goal_rate: 5.0                # [Hz] team goal republished (transient-local) for freshness
    marker_rate: 2.0              # [Hz] /sim/markers
    status_rate: 1.0              # [Hz] /sim/status (and at once on a collision)
    action_noise_std: 0.0         # [m/s] noise on executed velocities (core SimNoise)
    wait_for_robots: true         # keep time at 0 until every robot's cmd_vel/scan is connected
    wait_for_monitor: false       # ... and the team monitor's ground-truth subscription
    start_delay: 1.0              # [s wall] after everything is connected
    # Timing (mrnav_ros.sim.lockstep): lockstep stops time at every control tick until each
    # robot's command for it has arrived (at most lockstep_timeout wall seconds), so the loop
    # does not depend on the machine's speed; real_time_factor then only caps the speed.
    lockstep: false
    lockstep_timeout: 5.0         # [s wall]
    tick_clock_delay: 0.005       # [s wall] lockstep: a tick's clock follows its sensor data
    control_period: 0.5           # [s] the policy nodes' tick (1 / control_rate)
    start_on_tick: false          # start at t = control_period, the policy timers' first tick
                                  #   (implied by lockstep)
    # Sensor faults (mrnav_ros.sim.sensor_faults), for robustness runs:
    sensor_latency: 0.0           # [s] scans, mocap and odom show the state of this long ago
    scan_dropout: 0.0             # fraction of scan returns replaced by +inf (no return)
    publish_clock: true
    world_frame: world
    cmd_vel_topic_format: /{name}/cmd_vel
    scan_topic_format: /{name}/scan
    odom_topic_format: /{name}/odom
    pose_topic_format: /vrpn_mocap/{name}/pose
    goal_topic: /team/goal
