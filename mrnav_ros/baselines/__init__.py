"""Rule-based baselines the learned policy is compared against (paper Sec. IV-C).

- :mod:`mrnav_ros.baselines.apf`: the artificial potential field (APF) team controller after
  Balch's motor-schema / social-potential formations, with global obstacle knowledge.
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

__all__ = [
    "ApfForces",
    "ApfGains",
    "ObstacleField",
    "apf_actions",
    "apf_forces",
    "apf_velocity",
    "nearest_obstacle_points",
    "nearest_segment_points",
    "noise_directions",
]
