# Parameters of the guide-point node (mrnav_ros.nodes.guide_node): a planner with the map (or
# the one it makes from the team's scans) turns the team goal into guide points for the policy
# nodes (start those with -p goal_topic:=/team/guide). Not part of the paper's learned method; see docs/evaluation.md,
# "Guide points".
mrnav_guide:
  ros__parameters:
    map: narrow_passageway        # scenario name or YAML path: its obstacles are the map
    map_topic: ""                 # e.g. /map: a nav_msgs/OccupancyGrid (map_server,
                                  #   slam_toolbox) in world_frame instead of `map`
    map_unknown: occupied         # unknown (-1) map cells count as occupied | free
    map_occupied_threshold: 65    # [%] map cells at or above this are obstacles
    team: [robot1, robot2, robot3]
    team_config: ""               # "" = config/team.yaml
    pose_topic_format: /vrpn_mocap/{name}/pose
    goal_topic: /team/goal        # the team goal in (PointStamped, latched)
    guide_topic: /team/guide      # guide points out (PointStamped, latched QoS)
    world_frame: world
    rate: 5.0                     # [Hz] guide points published while the inputs are fresh
    input_timeout: 0.5            # [s] a pose older than this: publish nothing
    goal_timeout: 0.0             # [s] 0 = a goal never expires
    lookahead: 2.0                # [m] path length from the centroid to the guide point
    margin: 0.1                   # [m] clearance beyond R that the planned path keeps
    sensed_margin: 0.2            # [m] the same with map_source: scans, where the route
                                  #   falls back to 0 through gaps too narrow for it
    resolution: 0.1               # [m] grid cell
    line_of_sight: true           # farthest point of the stretch seen in a straight line
    warn_period: 2.0              # [s] between repeated warnings
    map_source: map               # map: the scenario `map` (or `map_topic`) | scans: map the
                                  #   site from the team's own scans (with `map_topic` set,
                                  #   its map is the prior the scans update)
    scan_topic_format: /{name}/scan   # with scans: every member's sensor_msgs/LaserScan
    lidar_mount_yaw: 0.0          # [rad] laser frame -> base_link (as the policy node's)
    scan_pose_tolerance: 0.05     # [s] a scan is placed at the mocap poses of its stamp; none
                                  #   this close: the scan is skipped
    sensed_unknown: free          # with scans: never-seen cells count as free | occupied
    map_resolution: 0.05          # [m] cell of the sensed map
    no_return_range: 2.0          # [m] a beam with no return (+inf) clears this far
    mate_tolerance: 0.1           # [m] returns within R + this of a member are the member
    replan_period: 2.0            # [s] at most this often a re-plan for cells that opened
    sensed_map_topic: /team/sensed_map  # with scans: nav_msgs/OccupancyGrid (transient-local)
    path_topic: /team/guide_path  # the route, nav_msgs/Path (transient-local)
    map_period: 1.0               # [s] between map and route messages
    status_topic: /team/guide_status  # diagnostic_msgs/DiagnosticArray, every tick
    markers_topic: /team/guide_markers  # robots, their scans' returns, the guide point
                                  #   (visualization_msgs/MarkerArray in world_frame)
    tick_sync: false              # true: no timer; one guide point per instant that is a
                                  #   multiple of 1/rate, once every member's pose (and, with
                                  #   scans, scan) of that stamp is in, stamped with it
                                  #   (mrnav-eval-loop sets it, at the control rate, in lockstep)
