# mrnav-sweep grid (mrnav_ros.sweep.grid): the paper's comparison, joint PPO against MAPPO and
# independent PPO, three seeds each, one equal budget per trial. The recipe (train: below) is
# to be replaced by the policy issue's final recipe; the budget by what the machine affords.
#   mrnav-sweep config/sweep_paper.yaml --sweep-dir runs/sweep_paper
#   mrnav-sweep --resume runs/sweep_paper                  # after a stop
#   mrnav-sweep-report runs/sweep_paper --out docs/figures/sweep_paper
sweep:
  name: paper
  methods: [joint, mappo, ippo]
  seeds: [1, 2, 3]
  budgets:
    - {time_budget: 7200}          # seconds of training per trial (mrnav-train --time-budget)
  train:
    sim_config: config/sim_train.yaml
    checkpoint_every: 25
  eval:
    select: validation200
    suites: [validation200, random100]
    horizon: 256
    safety_filter: model
    references: [apf, planner]
  resources:
    cpus_per_trial: 1
    torch_threads: 1
