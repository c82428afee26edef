"""Offline training (adds torch): the paper's networks, PPO in three modes, ONNX export.

- :mod:`mrnav_ros.train.networks`: robot-level policy and (centralized or per-robot) value.
- :mod:`mrnav_ros.train.ppo`: config, rollout buffer, GAE, losses and the training loop.
- :mod:`mrnav_ros.train.cli`: the ``mrnav-train`` console script.
- :mod:`mrnav_ros.train.export`: the ``mrnav-export`` console script (ONNX + JSON sidecar).

Nothing here is imported on the robot: the robot side uses :mod:`mrnav_ros.runtime`.
"""
