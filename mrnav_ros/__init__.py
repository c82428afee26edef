"""mrnav_ros: learned decentralized multi-robot navigation (Lin et al.) for ROS 2 Jazzy.

Layers, with dependencies pointing one way:

- ``mrnav_ros.core``: the ROS-free, torch-free definition of the paper's world (numpy only).
- ``mrnav_ros.sim``: the batched simulator (numpy + numba) built on the core.
- ``mrnav_ros.train``: the offline PPO trainer (adds torch).
- ``mrnav_ros.nodes``: the ROS 2 nodes (add rclpy and onnxruntime).
"""

__version__ = "0.1.0"
