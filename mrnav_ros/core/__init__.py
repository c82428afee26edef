"""The ROS-free core: the paper's world defined once (numpy + pyyaml; no rclpy, torch or numba)."""
