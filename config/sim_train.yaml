# The simulator config the shipped policy is trained with (mrnav-train --sim-config).
# Identical to config/sim.yaml except backend: fused (one compiled call per step, tested equal
# to the core functions; about 25% faster at W = 16).
# Batched simulator config (mrnav_ros.sim.world.BatchedWorld.from_config, SimNoise.load).
# Every key is optional (the values below are the code defaults); unknown keys are rejected.
sim:
  world:
    horizon: 256          # episode length limit [steps] = 128 s at dt = 0.5 s. Lower bound to
                          #   cross the arena: 10*sqrt(2) m / 0.7 m/s = 40 steps; detours take
                          #   several times that. The paper's T = 128 is the PPO rollout length.
                          #   null: no timeout (episodes end on success or collision only).
    scenes: pool          # pool | random | suite:<name> (suite:random100) | named:<a>,<b>,...
    pool_size: 1024       # generated random scenes in the pool (cached under
                          #   ~/.cache/mrnav_ros/scene_pools, or $MRNAV_ROS_CACHE)
    pool_seed: 0          # which block of generator seeds the pool uses
    symmetries: true      # pool: add the square arena's 8 symmetries of every scene
    order: cycle          # list sources (suite:, named:): cycle | random
    replay_failed: 0.0    # share of resets drawn from the scenes whose latest full-distance
                          #   episode failed (failure replay; pool or order: random lists)
    lidar: true           # false: every beam reads lidar_range (benchmarks only)
    backend: fused         # core (core numpy functions on the batch) | fused (one compiled
                          #   call per step; fastest for small B, tested equal to core)
    auto_reset: true      # true: a finished env resets within step() (training); false: it stays
                          #   frozen at its terminal state (done, status repeated, reward 0)
                          #   until reset_envs()
    seed: 0               # seeds scene draws, headings and noise
    progress: euclidean   # goal term's progress: euclidean (the paper's straight-line distance)
                          #   | geodesic (shortest path round the obstacles; ours, training
                          #   only: mrnav_ros.sim.geodesic)
  # Sim-to-real knobs (mrnav_ros.sim.noise.SimNoise), all off by default.
  noise:
    lidar_noise_std: 0.0  # [m] Gaussian noise per beam reading, clipped to [0, lidar_range]
    beam_dropout: 0.0     # probability a beam has no return (reads lidar_range)
    action_noise_std: 0.0 # [m/s] Gaussian noise on the executed velocity, per axis
    mocap_noise_std: 0.0  # [m] Gaussian noise on observed positions (motion capture), per axis
    obs_latency: 0        # [steps] the policy sees the observation from k steps ago
    command_delay: 0.0    # [s] largest delay before a command takes effect, U(0, this)
                          #   per env and step (the deployed loop's; < dt)
