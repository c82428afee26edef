# Parameters of the guide-point node (mrnav_ros.nodes.guide_node): a planner with the map turns
# the team goal into guide points for the policy nodes (start those with
# -p goal_topic:=/team/guide). Not part of the paper's learned method; see docs/evaluation.md,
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
    resolution: 0.1               # [m] grid cell
    line_of_sight: true           # farthest point of the stretch seen in a straight line
    warn_period: 2.0              # [s] between repeated warnings
