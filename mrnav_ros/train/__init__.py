"""Offline training (adds torch): the paper's networks, PPO in three modes, ONNX export.

- :mod:`mrnav_ros.train.networks`: robot-level policy and (centralized or per-robot) value.
- :mod:`mrnav_ros.train.config`: ``PPOConfig``, every training constant with its source.
- :mod:`mrnav_ros.train.objectives`: GAE and the clipped losses of the three modes.
- :mod:`mrnav_ros.train.lanes`: the rollout buffer and one lane of worlds per team size.
- :mod:`mrnav_ros.train.ppo`: the training loop.
- :mod:`mrnav_ros.train.anchor`: the teacher anchor of PPO fine-tuning.
- :mod:`mrnav_ros.train.validation`: validation200, which selects ``best.pt``.
- :mod:`mrnav_ros.train.run_log`: ``progress.csv`` and TensorBoard.
- :mod:`mrnav_ros.train.cli`: the ``mrnav-train`` console script.
- :mod:`mrnav_ros.train.export`: the ``mrnav-export`` console script (ONNX + JSON sidecar).
- :mod:`mrnav_ros.train.sidecar`: stamping a model and its sidecar so that each vouches for
  the other.
- :mod:`mrnav_ros.train.checkpoints`: reading checkpoints without running their code.
- :mod:`mrnav_ros.train.distill`: DAgger from the map-aware teacher (``mrnav-distill``).

Nothing here is imported on the robot: the robot side uses :mod:`mrnav_ros.runtime`.

Importing this package sets ``OMP_WAIT_POLICY=PASSIVE`` unless it is already set (it only has
an effect if torch is not imported yet). torch's OpenMP threads otherwise spin while waiting;
on the 2-core machines shared with other jobs that made 2-thread learning 5-25x slower than
1 thread (16 minibatch updates: 15-27 s instead of 2-6 s), while passive waiting kept 2 threads
within about 2x of 1 thread under the same load and cost little when the cores are idle.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
