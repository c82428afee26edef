# Parameters of the per-robot policy node (mrnav_ros.nodes.policy_node), one node per robot:
#   python -m mrnav_ros.nodes.policy_node --ros-args -r __ns:=/robot1 \
#       --params-file config/policy_node.yaml
# "/**/mrnav_policy" matches the node in any namespace (/robot1/mrnav_policy, ...).
/**/mrnav_policy:
  ros__parameters:
    # Who am I: default = the last part of the namespace (/robot1 -> robot1).
    robot_name: ""
    # The team in index order (teammates enter the observation in this order).
    team: [robot1, robot2, robot3]
    # Mocap poses (geometry_msgs/PoseStamped), one topic per robot; vrpn_mocap's naming.
    pose_topic_format: /vrpn_mocap/{name}/pose
    # Relative topics resolve in the robot's namespace (/robot1/scan, ...).
    scan_topic: scan              # sensor_msgs/LaserScan from rplidar_ros
    odom_topic: odom              # nav_msgs/Odometry, twist in base_link
    cmd_vel_topic: cmd_vel
    status_topic: status          # diagnostic_msgs/DiagnosticArray
    goal_topic: /team/goal        # latched (transient-local) or volatile publishers, e.g. RViz
                                  #   "2D Goal Pose": goal_topic /goal_pose, goal_type pose,
                                  #   goal_timeout 0
    goal_type: point              # point (PointStamped) or pose (PoseStamped)
    # The exported policy: a name under models/ or a path; its .json sidecar must sit next to it.
    model_path: mrnav_policy.onnx
    team_config: ""               # "" = config/team.yaml
    control_rate: 2.0             # [Hz] = 1 / trained dt
    watchdog_rate: 20.0           # [Hz] input freshness checks between ticks
    input_timeout: 0.5            # [s] scan, poses, odom older than this -> zero velocity
    goal_timeout: 0.5             # [s] goal older than this -> zero; 0 = a latched goal never expires
    velocity_source: odom         # odom (twist of odom) or command (last published command)
    v_max: 0.0                    # [m/s] 0 = the team spec's v_max (never above it)
    # Yaw of the laser frame in base_link [rad]. rplidar_ros' laser frame is the device frame
    # turned 180 deg: an A2 mounted with its cable side facing backwards has yaw pi.
    lidar_mount_yaw: 0.0
    min_scan_coverage: 1.0        # fraction of policy beams that must contain a dense beam
    allow_nan_ranges: false       # true: NaN ranges are ignored (REP-117 "invalid"), not refused
    cmd_vel_stamped: false        # true: geometry_msgs/TwistStamped instead of Twist
    base_frame: base_link         # frame_id of TwistStamped
    world_frame: world            # frame of the mocap poses; a goal in another frame is refused
                                  #   ("" = any frame; an empty goal frame_id counts as this one)
    tick_on_scan: false           # true: run a control step on a scan arrival (rate-limited)
    tick_sync: false              # true: a tick waits for an overdue scan, pose or odom
                                  #   (at most tick_sync_timeout, and no stale-input zero is
                                  #   sent while it waits); the sim-in-the-loop sets it
    tick_sync_timeout: 0.5        # [s wall]
    warn_period: 2.0              # [s] between repeated stale-input warnings
    safety_filter: model          # lidar speed cap after the policy (not in the paper):
                                  #   model = as the model was trained (its sidecar), off,
                                  #   or a margin in metres (mrnav_ros.core.safety)
    safety_filter_age: true       # the filter first takes off each clearance the way the robot
                                  #   has covered towards it since the scan and poses of the
                                  #   tick were stamped (their age x the command it is driving)
    stall_escape: model           # map-free stall escape before the policy (not in the paper):
                                  #   model = as the model's sidecar records, on, or off
                                  #   (mrnav_ros.core.escape)
    command_gain: model           # gain on the commands before the clip and the filter (not in
                                  #   the paper): model = what the sidecar records for the
                                  #   team's size, or off (mrnav_ros.core.command_gain)
    memory_reset_distance: 0.5    # [m] a recurrent model's state h is zeroed when the goal
                                  #   moves farther than this (and at start); a stale tick
                                  #   does not advance it (mrnav_ros.nodes.memory)
    memory_reset_jump: 1.0        # [m] ... and when the robot's pose jumps farther than this
                                  #   between driving ticks (a new episode in a simulator)
