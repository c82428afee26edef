# mrnav-sweep grid (mrnav_ros.sweep.grid): a smoke-scale comparison that proves the pipeline
# (sweep, resume, evaluation, figures) in about 20 minutes on one core. Its budget is about
# 0.1 % of the paper's 49M team-steps: its numbers do not decide the methods' ordering.
#   mrnav-sweep config/sweep_smoke.yaml --sweep-dir runs/sweep_smoke --max-concurrent 1
#   mrnav-sweep-report runs/sweep_smoke --out docs/figures/sweep_smoke
sweep:
  name: smoke
  methods: [joint, mappo, ippo]
  seeds: [1, 2]
  budgets:
    - {total_steps: 49152, time_budget: 180}   # 24 iterations of W=16 x T=128, capped at 180 s
  train:                                       # PPO from scratch, config/train.yaml otherwise
    sim_config: config/sim_train.yaml
    checkpoint_every: 8
    tensorboard: false
  eval:
    select: validation200
    suites: [validation200, random100]
    horizon: 256
    safety_filter: model
    references: [apf, planner]
  resources:
    cpus_per_trial: 1
    torch_threads: 1
