"""A map-free reference: the teacher on the obstacles the team has sensed, not on the map.

The reference planner and the map-aware teacher (:mod:`mrnav_ros.sim.teacher`) know the whole
map; the paper's robots see 2 m of lidar. How much of the gap between them is the map? This
controller answers with the teacher's own control law, planned on what the team's lidar rays
have hit (:mod:`mrnav_ros.sim.sensed_teacher`): this episode so far (``sensing="seen"``, a
memory of what the team has seen, as a mapping robot would build), or at this step only
(``"visible"``, the paper's reactive view). Space not yet sensed counts as free, the
optimistic assumption of planning in unknown terrain. It is the teacher the recurrent student
is distilled from (``mrnav-distill --teacher-sensing seen``) and the reference of the
efficiency bar (``mrnav-eval --teacher --teacher-sensing seen``).

It pools the three robots' views and knows the arena's outline; it is a reference and a
teacher, not a method the robots run.
"""

from __future__ import annotations

from typing import Any

from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.evaluation.controllers import TeacherController
from mrnav_ros.sim.sensed_teacher import SENSING, SensedTeacherFields

__all__ = ["SENSING", "SensedTeacherController"]


class SensedTeacherController(TeacherController):
    """:class:`TeacherController` planning on the sensed obstacles (``seen`` or ``visible``)."""

    def __init__(self, spec: TeamSpec, config: Any = None, name: str = "teacher",
                 sensing: str = "seen") -> None:
        """The teacher with ``config``; ``sensing`` is ``"seen"`` or ``"visible"``."""
        if sensing not in SENSING:
            raise ValueError(f"SensedTeacherController: sensing must be one of {SENSING}, "
                             f"got {sensing!r}")
        super().__init__(spec, config, name)
        self.sensing = sensing

    def reset(self, scenarios: Any) -> None:
        """Start every scene with nothing sensed yet (the first act senses the starts)."""
        self._single = isinstance(scenarios, Scenario)
        items = [scenarios] if self._single else list(scenarios)
        if not items:
            raise ValueError(f"{type(self).__name__}.reset: no scenarios")
        self.fields = SensedTeacherFields(self.spec, len(items), self.config, self.sensing)
        for i, sc in enumerate(items):
            self.fields.assign(i, sc)

    @property
    def recomputed(self) -> int:
        """Plans made so far (the first of each episode included)."""
        return 0 if self.fields is None else int(self.fields.computed)
