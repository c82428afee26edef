"""Model selection: an in-memory policy on the validation200 suite, as the evaluator runs it.

Both trainers (:mod:`mrnav_ros.train.ppo` and :mod:`mrnav_ros.train.distill`) select their
``best.pt`` by :func:`validate`: the deterministic mean action through
:class:`~mrnav_ros.episodes.controllers.TorchPolicyController` on the scenes and headings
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

from mrnav_ros.core.escape import EscapeConfig
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import TeamSpec

__all__ = ["CONNECTIVITY_FLOOR", "NO_SELECTION", "VALIDATION_SUITE", "selection_key",
           "stored_selection", "validate"]

VALIDATION_SUITE = "validation200"
"""The suite that selects checkpoints."""


def validate(policy: Any, spec: TeamSpec, safety: SafetyFilter | None = None,
             horizon: int = 256, prefix: str = "val",
             suite: str = VALIDATION_SUITE,
             escape: EscapeConfig | None = None) -> dict[str, float]:
    """``policy`` on ``suite``: ``{prefix}_success``, ``_collision``, ``_efficiency``, ...

    ``safety``: the lidar safety filter between the policy and the world (None: off).
    ``escape``: the stall escape in front of the policy (None: off). The headings are
    ``mrnav-eval``'s (seed 0).
    """
    from mrnav_ros.core.metrics import summarize
    from mrnav_ros.episodes.controllers import EscapingController, TorchPolicyController
    from mrnav_ros.episodes.run import prepare_scenes, run_episodes

    scenes = prepare_scenes(spec, [suite], [], seed=0)
    controller: Any = TorchPolicyController(policy, spec, safety=safety)
    if escape is not None:
        controller = EscapingController(controller, spec, escape)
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


CONNECTIVITY_FLOOR = -0.05
"""The bar's connectivity floor (issue 17): a checkpoint below it ranks after every one that
meets it, whatever their success."""

NO_SELECTION: tuple[float, float, float] = (-1.0, -1.0, -1.0)
"""The key before any validation (every real key is larger)."""


def selection_key(row: dict[str, float], prefixes: tuple[str, ...] = ("val",),
                  sizes: tuple[str, ...] = ()) -> tuple[float, float, float]:
    """(connectivity floor met, mean success, mean efficiency): larger is better.

    Success and efficiency are averaged over the validations ``prefixes`` and ``sizes``. The
    first entry is 1.0 when the mean connectivity over ``prefixes`` (the team spec's N, with
    and without the filter) is at least :data:`CONNECTIVITY_FLOOR` and so is each of
    ``sizes``' (the other team sizes of a mixed run, each on its own: a size whose team
    stretches cannot hide behind another's), else 0.0; so a checkpoint that keeps the team
    together wins over one that succeeds more often by letting it stretch. Ties go to
    success, then efficiency.
    """
    every = (*prefixes, *sizes)
    n = len(every)
    success = sum(row[f"{p}_success"] for p in every) / n
    efficiency = sum(row[f"{p}_efficiency"] for p in every) / n
    connectivity = sum(row[f"{p}_connectivity"] for p in prefixes) / len(prefixes)
    floor = connectivity >= CONNECTIVITY_FLOOR and all(
        row[f"{p}_connectivity"] >= CONNECTIVITY_FLOOR for p in sizes)
    return float(floor), success, efficiency


def stored_selection(best: Any) -> tuple[float, float, float]:
    """A checkpoint's stored ``best`` key as a :func:`selection_key` triple.

    Checkpoints written before the connectivity floor store (success, efficiency); their
    floor entry is unknown and counts as unmet, so the resumed run's first checkpoint that
    meets the floor replaces their ``best.pt``.
    """
    key = tuple(float(v) for v in (best if best is not None else NO_SELECTION))
    if len(key) == 2:
        return (0.0, *key)
    if len(key) != 3:
        raise ValueError(f"stored selection key must have 2 or 3 entries, got {best!r}")
    return key  # type: ignore[return-value]
