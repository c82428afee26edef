"""Seed-by-method sweeps of ``mrnav-train`` on Ray Tune, and the paper's figures from them.

- :mod:`mrnav_ros.sweep.grid`: the YAML grid (methods x seeds x budgets, ``mrnav-train``
  overrides, the evaluation protocol); no Ray, no torch.
- :mod:`mrnav_ros.sweep.trial`: one trial = one ``mrnav-train`` subprocess in its own run
  directory (resumed with ``--resume``), then ``mrnav-eval`` of its selected checkpoint;
  results are cached in the run directory.
- :mod:`mrnav_ros.sweep.run`: ``mrnav-sweep``, the Ray Tune driver (local Ray by default,
  ``--address`` for a cluster; ``--resume`` restores a killed sweep).
- :mod:`mrnav_ros.sweep.report`: ``mrnav-sweep-report``, evaluation of every trial and the
  references, convergence curves, metric bars and a markdown table.

The trainer and the evaluator are used only through their command lines (``mrnav-train``,
``mrnav-eval``), so this package imports neither torch nor the trainer.
"""
