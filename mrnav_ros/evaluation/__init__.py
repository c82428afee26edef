"""Evaluation of team controllers with the paper's metrics, and the ``mrnav-eval`` command.

The metrics are success rate, connectivity and efficiency (paper Sec. IV-C).

- :mod:`mrnav_ros.evaluation.controllers`: the :class:`TeamController` protocol and its
  implementations (ONNX policy, trainer checkpoint, APF baseline).
- :mod:`mrnav_ros.evaluation.evaluate`: the batched evaluation protocol and the CLI.
- :mod:`mrnav_ros.evaluation.results`: the results' types and their files (``results.json``,
  ``results.md``, figures), shared with ``mrnav-eval-loop``.
- :mod:`mrnav_ros.evaluation.plots`: metric bar charts and training curves.
- :mod:`mrnav_ros.evaluation.bound`: an upper bound of the efficiency any team could reach on
  a scene, and the ``mrnav-bound`` command.

Importing this package imports neither torch nor matplotlib.
"""

from mrnav_ros.evaluation.controllers import (
    ApfController,
    CheckpointController,
    OnnxController,
    TeamController,
    TeamState,
    TorchPolicyController,
)

__all__ = [
    "ApfController",
    "CheckpointController",
    "OnnxController",
    "TeamController",
    "TeamState",
    "TorchPolicyController",
]
