"""The batched simulator (numpy + numba) built on :mod:`mrnav_ros.core`.

- :mod:`mrnav_ros.sim.world`: :class:`~mrnav_ros.sim.world.BatchedWorld`, B environments x N
  robots with per-environment automatic reset; :mod:`mrnav_ros.sim.step_out` is what a step
  returns, :mod:`mrnav_ros.sim.goal_curriculum` the training goal curriculum.
- :mod:`mrnav_ros.sim.scene_bank`: the scene sources (cached pool, fresh, list) and the bank.
- :mod:`mrnav_ros.sim.geometry_kernels`: the numba kernels of the sector lidar and the swept
  collisions, on the obstacle table of :mod:`mrnav_ros.sim.packed_scenes`.
- :mod:`mrnav_ros.sim.fused_step`: the whole world step in one numba kernel
  (``backend="fused"``).
- :mod:`mrnav_ros.sim.noise`: the sim-to-real knobs (:class:`~mrnav_ros.sim.noise.SimNoise`).
- :mod:`mrnav_ros.sim.pettingzoo_env` and :mod:`mrnav_ros.sim.gym_vector`: thin adapters.
- :mod:`mrnav_ros.sim.benchmark`: ``mrnav-bench-sim``, team-steps per second.

Nothing is imported here, so ``import mrnav_ros.sim.noise`` stays cheap.
"""
