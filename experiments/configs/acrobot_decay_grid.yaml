# DQN on Acrobot-v1: adaptive n (n_max 8) over a grid of decays d, beside fixed n = 1, 2, 3, 4, 8;
# 8 seeds each, all 80 rows in one compiled program (n and d are data). A probe of why adaptive
# learns slower than n = 1 and n = 3 here (docs/analysis.md); about 13 minutes on 2 CPU cores.
# Regenerate: python experiments/sweep.py experiments/configs/acrobot_decay_grid.yaml --out runs/dqn/acrobot_decay_grid
#   then: python experiments/collect.py runs/dqn/acrobot_decay_grid dqn_acrobot_decay_grid Acrobot-v1
agent: dqn
config:
  env: Acrobot-v1
  steps: 300000
  seeds: 8
  seed: 2000
  eval_every: 25000
  eval_episodes: 16
variants:
  - {label: adaptive d=0.1, target: adaptive, n_max: 8, decay: 0.1, decay_unit: buffer}
  - {label: adaptive d=0.25, target: adaptive, n_max: 8, decay: 0.25, decay_unit: buffer}
  - {label: adaptive d=0.5, target: adaptive, n_max: 8, decay: 0.5, decay_unit: buffer}
  - {label: adaptive d=1, target: adaptive, n_max: 8, decay: 1.0, decay_unit: buffer}
  - {label: adaptive d=2, target: adaptive, n_max: 8, decay: 2.0, decay_unit: buffer}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
  - {label: n=3, target: nstep, n: 3}
  - {label: n=4, target: nstep, n: 4}
  - {label: n=8, target: nstep, n: 8}
