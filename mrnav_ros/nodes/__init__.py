"""ROS 2 Jazzy nodes: thin adapters around the ROS-free core.

- :mod:`mrnav_ros.nodes.policy_node`: one per robot; scan + odom + mocap poses + team goal ->
  the exported ONNX policy -> ``cmd_vel`` (robot side: rclpy, messages, numpy, onnxruntime).
- :mod:`mrnav_ros.nodes.sim_node`: sim-in-the-loop fake robots (the batched world with B=1)
  that publish RPLIDAR-like scans, odometry, mocap poses, markers and ``/clock``.
- :mod:`mrnav_ros.nodes.team_monitor`: the paper's metrics live from ground truth; writes the
  episode's JSON result and trajectory figure.
- :mod:`mrnav_ros.nodes.watchdog`: the policy node's decisions as pure functions (no rclpy);
  :mod:`mrnav_ros.nodes.policy_tick`: a tick's command and status report (no rclpy).
- :mod:`mrnav_ros.nodes.fake_robots`: the sim node's ROS-free parts (output schedule,
  odometry, collision report); :mod:`mrnav_ros.nodes.sim_markers`: its ``/sim/markers``.
- :mod:`mrnav_ros.nodes.parameters`: typed parameter declaration, the team's names and topics.
- :mod:`mrnav_ros.nodes.qos`: every topic's QoS profile, defined once.
- :mod:`mrnav_ros.nodes.lifecycle`: the nodes' shared ``main()``: start-up errors (exit code 2),
  SIGINT/SIGTERM-aware spin, clean shutdown.
- :mod:`mrnav_ros.nodes.benchmark`: per-tick processing time and scan-to-cmd_vel latency.

Importing this package imports nothing else: each node module is loaded on its own.
"""
