# PPO training config (mrnav_ros.train.config.PPOConfig; each field's docstring gives its source).
# Paper values (Lin et al., Sec. IV-A): E=4, W=16, T=128, Adam, lr 2.5e-4 then 5e-5 for the
# second half, I=24000 iterations (= 49,152,000 team-steps). Unknown keys are rejected.
# Command-line options (mrnav-train --help) override these.
train:
  mode: joint               # joint (paper) | mappo | ippo
  seed: 1
  total_steps: 49152000     # team-steps = I * W * T (paper)
  time_budget: 0.0          # seconds of training; 0 = no limit
  num_envs: 16              # W (paper)
  num_steps: 128            # T, rollout length per worker (paper)
  sim_config: ""            # simulator YAML (scenes, horizon, noise); "" = config/sim.yaml
  update_epochs: 4          # E (paper)
  num_minibatches: 4        # CleanRL default (paper silent)
  learning_rate: 2.5e-4     # first half (paper)
  learning_rate_late: 5.0e-5  # second half (paper)
  lr_switch: 0.5            # fraction of the budget where lr drops (paper: half)
  adam_eps: 1.0e-5          # CleanRL / Engstrom et al. 2020
  gamma: 0.99               # common default (paper silent)
  gae_lambda: 0.95          # Schulman et al. 2016 (paper silent)
  clip_coef: 0.2            # Schulman et al. 2017
  ent_coef: 0.0             # CleanRL continuous default (paper silent)
  vf_coef: 0.5              # CleanRL default
  max_grad_norm: 0.5        # CleanRL default; policy and value clipped separately
  reward_scale: 0.01        # team reward x this before GAE: value targets of order 1 (ours)
  smoothness_warmup: 0.5    # w_p ramps 0 -> 5 over the first half (ours; see PPOConfig)
  goal_curriculum: 0.3       # goals pulled towards the start, fraction 0.2 -> 1 over the
  goal_curriculum_start: 0.2 #   first 30 % of the budget, then the paper's scenes (ours)
  collision_bootstrap: true # a crash ends the episode but the learner bootstraps V after it:
                            #   never an escape from per-step penalties (ours; see PPOConfig)
  norm_adv: true            # per-minibatch advantage normalisation (CleanRL)
  init_std: 0.2             # initial action sigma / v_max (ours; see PPOConfig)
  policy_frame: goal        # goal: networks turn each observation so the team goal is along +x
                            #   (ours; see PPOConfig) | body: the observation as it is (paper)
  safety_margin: -1.0       # lidar safety filter between sampled and executed actions, margin
                            #   [m]; < 0 = off (ours, not in the paper; mrnav_ros.core.safety)
  safety_project: 4         # filter: sliding projections on the tightest caps
  safety_teammates: true    # filter: also cap the approach towards teammates
  init_from: ""             # checkpoint whose weights start the run (fine-tuning); "" = fresh
                            # (its reward weights may differ from --team's; not its obs/action)
  teacher_coef: 0.0         # teacher anchor: weight of MSE/v_max^2 to the map-aware teacher on
  teacher_decay: 0.5        #   every rollout state, falling to 0 over this budget share (ours)
  value_warmup: 0           # iterations that fit only the value first (fine-tuning; ours)
  eval_every: 0             # iterations between validation200 runs that keep best.pt (0: never)
  torch_threads: 2
  checkpoint_every: 50      # iterations
  export_at_end: true       # <run_dir>/policy.onnx + policy.json
  tensorboard: true
  progress_bar: true
