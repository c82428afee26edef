"""Running team controllers over scenes: the layer under the evaluator and the trainers.

- :mod:`mrnav_ros.episodes.controllers`: the :class:`TeamController` protocol, the learned
  policy's controllers (ONNX file, in-memory network) and the stall escape around them.
- :mod:`mrnav_ros.episodes.run`: :func:`prepare_scenes` and :func:`run_episodes`, the batched
  episode runner both ``mrnav-eval`` and the trainers' validation use.

It imports the core and the simulator, never ``mrnav_ros.evaluation`` or
``mrnav_ros.train``; torch only inside ``TorchPolicyController``.
"""
