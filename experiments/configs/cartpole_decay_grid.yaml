# DQN on CartPole-v1: adaptive n (n_max 8) at three decays d beside fixed n = 1, 3, 8; 8 fresh
# seeds each, all 48 rows in one compiled program. The CartPole counterpart of
# acrobot_decay_grid.yaml (docs/analysis.md); about 15 minutes on 2 CPU cores.
# Regenerate: python experiments/sweep.py experiments/configs/cartpole_decay_grid.yaml --out runs/dqn/cartpole_decay_grid
#   then: python experiments/collect.py runs/dqn/cartpole_decay_grid dqn_cartpole_decay_grid CartPole-v1
agent: dqn
config:
  env: CartPole-v1
  steps: 300000
  seeds: 8
  seed: 2000
  eval_every: 25000
  eval_episodes: 16
variants:
  - {label: adaptive d=0.1, target: adaptive, n_max: 8, decay: 0.1, decay_unit: buffer}
  - {label: adaptive d=0.25, target: adaptive, n_max: 8, decay: 0.25, decay_unit: buffer}
  - {label: adaptive d=1, target: adaptive, n_max: 8, decay: 1.0, decay_unit: buffer}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=3, target: nstep, n: 3}
  - {label: n=8, target: nstep, n: 8}
