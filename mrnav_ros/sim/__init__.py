"""The batched simulator (numpy + numba) built on :mod:`mrnav_ros.core`.

- :mod:`mrnav_ros.sim.world`: :class:`~mrnav_ros.sim.world.BatchedWorld`, B environments x N
  robots with per-environment automatic reset, and its scene sources.
- :mod:`mrnav_ros.sim.kernels`: the numba kernels (sector lidar, swept collisions, fused step).
- :mod:`mrnav_ros.sim.noise`: the sim-to-real knobs (:class:`~mrnav_ros.sim.noise.SimNoise`).
- :mod:`mrnav_ros.sim.pettingzoo_env` and :mod:`mrnav_ros.sim.gym_vector`: thin adapters.
- :mod:`mrnav_ros.sim.benchmark`: ``mrnav-bench-sim``, team-steps per second.

Nothing is imported here, so ``import mrnav_ros.sim.noise`` stays cheap.
"""
