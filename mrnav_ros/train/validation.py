"""Model selection: an in-memory policy on the validation200 suite, as the evaluator runs it.

Both trainers (:mod:`mrnav_ros.train.ppo` and :mod:`mrnav_ros.train.distill`) select their
``best.pt`` by :func:`validate`: the deterministic mean action through
:class:`~mrnav_ros.evaluation.controllers.TorchPolicyController` on the scenes and headings
that ``mrnav-eval --suite validation200`` runs, so a validation figure in a training log is the
figure ``mrnav-eval --checkpoint RUN_DIR/best.pt --suite validation200`` reproduces. The
exported ONNX model of the same weights can differ by an episode or three in 200: torch and
onnxruntime round differently in the last bits, and a few scenes flip outcome on such
differences (the shipped model: 0.885 / 0.735 here, 0.870 / 0.730 in ``mrnav-eval --policy``,
filter on / off). The random100 suite is never used here (it is reported once, for the
shipped model).
"""

from __future__ import annotations

from typing import Any

from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import TeamSpec

__all__ = ["VALIDATION_SUITE", "selection_key", "validate"]

VALIDATION_SUITE = "validation200"
"""The suite that selects checkpoints."""


def validate(policy: Any, spec: TeamSpec, safety: SafetyFilter | None = None,
             horizon: int = 256, prefix: str = "val",
             suite: str = VALIDATION_SUITE) -> dict[str, float]:
    """``policy`` on ``suite``: ``{prefix}_success``, ``_collision``, ``_efficiency``, ...

    ``safety``: the lidar safety filter between the policy and the world (None: off). The
    headings are ``mrnav-eval``'s (seed 0).
    """
    from mrnav_ros.core.metrics import summarize
    from mrnav_ros.evaluation.controllers import TorchPolicyController
    from mrnav_ros.evaluation.evaluate import prepare_scenes, run_episodes

    scenes = prepare_scenes(spec, [suite], [], seed=0)
    controller = TorchPolicyController(policy, spec, safety=safety)
    was_training = policy.training
    policy.eval()
    try:
        results = run_episodes(controller, scenes, spec, horizon=horizon)
    finally:
        policy.train(was_training)
    summary = summarize([r.record for r in results], spec)
    return {f"{prefix}_success": float(summary["success_rate"]),
            f"{prefix}_collision": float(summary["collision_rate"]),
            f"{prefix}_efficiency": float(summary["efficiency"]),
            f"{prefix}_connectivity": float(summary["connectivity"])}


def selection_key(row: dict[str, float], prefixes: tuple[str, ...] = ("val",)) -> tuple[float,
                                                                                      float]:
    """(mean success, mean efficiency) over the validations ``prefixes``: larger is better."""
    success = sum(row[f"{p}_success"] for p in prefixes) / len(prefixes)
    efficiency = sum(row[f"{p}_efficiency"] for p in prefixes) / len(prefixes)
    return success, efficiency
