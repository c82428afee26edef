"""Rule-based baselines the learned policy is compared against (paper Sec. IV-C).

- :mod:`mrnav_ros.baselines.apf`: the artificial potential field (APF) team controller after
  Balch's motor-schema / social-potential formations, with global obstacle knowledge.
- :mod:`mrnav_ros.baselines.planner`: a centralized reference planner with the whole map that
  plans all robots jointly (not in the paper; a yardstick for what a team can reach).
"""

from mrnav_ros.baselines.apf import (
    ApfForces,
    ApfGains,
    ObstacleField,
    apf_actions,
    apf_forces,
    apf_velocity,
    nearest_obstacle_points,
    nearest_segment_points,
    noise_directions,
)
from mrnav_ros.baselines.planner import PlannerConfig, PlannerController, TeamPlan, plan_team

__all__ = [
    "ApfForces",
    "ApfGains",
    "ObstacleField",
    "PlannerConfig",
    "PlannerController",
    "TeamPlan",
    "apf_actions",
    "apf_forces",
    "apf_velocity",
    "nearest_obstacle_points",
    "nearest_segment_points",
    "noise_directions",
    "plan_team",
]
