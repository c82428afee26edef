"""A map-free reference: the teacher on the obstacles the team has sensed, not on the map.

The reference planner and the teacher (:mod:`mrnav_ros.sim.teacher`) know the whole map; the
paper's robots see 2 m of lidar. How much of the gap between them is the map? This controller
answers with the teacher's own control law, planned each step on what the team could have
sensed so far instead of on the map:

- **sensed region**: the union of discs of ``lidar_range`` around every robot, at every
  position it has held this episode (``sensing="seen"``: a memory of what the team has seen,
  as a mapping robot would build), or at its current positions only (``sensing="visible"``:
  no memory, as the paper's reactive policy has);
- **sensed obstacles**: each obstacle polygon clipped to that region (shapely); space not yet
  sensed counts as free, the optimistic assumption of planning in unknown terrain;
- the teacher's fields (:func:`mrnav_ros.sim.teacher_fields.scene_fields`) are recomputed
  whenever the sensed obstacles change.

It is an optimistic stand-in for a robot with that sensing: the discs see through walls and
pool all three robots' views, and the arena border is known. It is a reference for the
evaluation, not a method the robots run.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.evaluation.controllers import TeacherController, TeamState

__all__ = ["SENSING", "SensedObstacles", "SensedTeacherController"]

SENSING = ("map", "seen", "visible")
"""What the teacher plans on: the whole map, what the team has sensed, or senses now."""

MOVE_TOL = 0.05
"""With memory, the sensed region is extended once a robot has moved this far [m]."""


class SensedObstacles:
    """One scene's obstacles as far as the team has sensed them (see the module docstring)."""

    def __init__(self, scenario: Scenario, sense_range: float, memory: bool) -> None:
        """Obstacles of ``scenario``; discs of ``sense_range`` [m]; ``memory``: keep them."""
        if not sense_range > 0:
            raise ValueError(f"SensedObstacles: sense_range must be > 0, got {sense_range!r}")
        self.scenario = scenario
        self.sense_range = float(sense_range)
        self.memory = bool(memory)
        self._polygons = [Polygon(p) for p in scenario.obstacles]
        self.region: Any = None
        """The sensed region (a shapely geometry; None before the first update)."""
        self._last: np.ndarray | None = None
        self._signature: tuple[float, ...] | None = None

    def update(self, positions: np.ndarray) -> Scenario | None:
        """Sense from ``positions (N, 2)``; the scenario of the sensed obstacles if changed."""
        positions = np.asarray(positions, dtype=np.float64)
        if self.memory and self._last is not None and \
                np.abs(positions - self._last).max() < MOVE_TOL:
            return None
        discs = unary_union([Point(*p).buffer(self.sense_range, 16) for p in positions])
        self.region = discs if not self.memory or self.region is None else \
            self.region.union(discs)
        self._last = positions.copy()
        sensed = self.obstacles()
        signature = tuple(np.round(np.concatenate([p.ravel() for p in sensed]), 3)) \
            if sensed else ()
        if signature == self._signature:
            return None
        self._signature = signature
        return dataclasses.replace(self.scenario, obstacles=sensed)

    def obstacles(self) -> tuple[np.ndarray, ...]:
        """The obstacle polygons clipped to the sensed region, counter-clockwise."""
        out: list[np.ndarray] = []
        for polygon in self._polygons:
            part = polygon.intersection(self.region)
            for piece in getattr(part, "geoms", [part]):
                if isinstance(piece, Polygon) and piece.area > 1e-6:
                    ring = shapely.geometry.polygon.orient(piece, 1.0).exterior.coords
                    out.append(np.asarray(ring, dtype=np.float64)[:-1])
        return tuple(out)


class SensedTeacherController(TeacherController):
    """:class:`TeacherController` planning on the sensed obstacles (``seen`` or ``visible``)."""

    def __init__(self, spec: TeamSpec, config: Any = None, name: str = "teacher",
                 sensing: str = "seen") -> None:
        """The teacher with ``config``; ``sensing`` is ``"seen"`` or ``"visible"``."""
        if sensing not in SENSING[1:]:
            raise ValueError(f"SensedTeacherController: sensing must be one of {SENSING[1:]}, "
                             f"got {sensing!r}")
        super().__init__(spec, config, name)
        self.sensing = sensing
        self.sensed: list[SensedObstacles] = []
        self.recomputed = 0
        """Field recomputations so far (each costs about 0.1 s)."""

    def reset(self, scenarios: Any) -> None:
        """Start every scene with nothing sensed yet (the first act senses the starts)."""
        items = self._new_fields(scenarios)
        self.sensed = [SensedObstacles(sc, self.spec.lidar_range, self.sensing == "seen")
                       for sc in items]

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """Sense from the current positions, refresh changed fields, act as the teacher."""
        if state is None:
            raise ValueError("SensedTeacherController: needs the world state (positions)")
        if not self.sensed:
            raise RuntimeError("SensedTeacherController: call reset(scenarios) before act()")
        pos = np.asarray(state.positions, dtype=np.float64)
        batch = pos[None] if self._single else pos
        if batch.shape[0] != len(self.sensed):
            raise ValueError(f"SensedTeacherController: positions {pos.shape} do not match "
                             f"the {len(self.sensed)} scenario(s) given to reset()")
        for env, sensed in enumerate(self.sensed):
            scenario = sensed.update(batch[env])
            if scenario is not None:
                self.fields.assign(env, scenario)
                self.recomputed += 1
        return super().act(observations, state)
