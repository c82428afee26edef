# mrnav-sweep grid (mrnav_ros.sweep.grid): the paper's comparison, joint PPO against MAPPO and
# independent PPO, three seeds each, at one equal budget per trial, with the shipped model's
# last-stage recipe (docs/training.md): PPO behind the 0.05 m filter, starting from the stage-2
# model, with the deployed loop's command delay, a value warm-up and validation200 selection.
# Every trial starts from the same weights, so this compares the three methods as fine-tuners
# of one policy; from scratch at the paper's scale is the budget line in the comment below.
#   git show 176dd60:models/mrnav_policy.onnx > runs/stage2/mrnav_policy.onnx   # the start
#   git show 176dd60:models/mrnav_policy.json > runs/stage2/mrnav_policy.json
#   mrnav-sweep config/sweep_paper.yaml --sweep-dir runs/sweep_paper
#   mrnav-sweep --resume runs/sweep_paper                  # after a stop
#   mrnav-sweep-report runs/sweep_paper --out docs/figures/sweep_paper
# From scratch (the paper's setting): drop init_from and value_warmup, set sim_config to
# config/sim_train.yaml and the budget to {time_budget: 7200} (9 x 2 h: a cluster's job).
sweep:
  name: paper
  methods: [joint, mappo, ippo]
  seeds: [1, 2, 3]
  budgets:
    - {time_budget: 600}           # seconds of training per trial (mrnav-train --time-budget);
                                   #   the shipped stage peaked at 410 s
  train:
    sim_config: config/sim_train_delay.yaml
    init_from: runs/stage2/mrnav_policy.onnx
    safety_margin: 0.05
    learning_rate: 5.0e-05
    learning_rate_late: 5.0e-05
    goal_curriculum: 0.0
    smoothness_warmup: 0.0
    value_warmup: 20
    eval_every: 20
    checkpoint_every: 10
  eval:
    select: validation200
    checkpoint: last               # the policy at the end of the equal budget: with the
                                   #   connectivity floor first, every trial's best.pt is its
                                   #   start (iteration 20, before any policy update)
    suites: [validation200, random100]
    horizon: 256
    safety_filter: model
    references: [apf, planner]
  resources:
    cpus_per_trial: 1
    torch_threads: 1
