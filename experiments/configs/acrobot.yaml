# DQN on Acrobot-v1 (gymnax): adaptive n vs n = 3 vs n = 1, 8 seeds each, one compiled program;
# the issue's second quick check beside CartPole (a CPU run: about 10 minutes on 2 cores).
# Regenerate: python experiments/sweep.py experiments/configs/acrobot.yaml --out runs/dqn/acrobot
#   then: python experiments/collect.py runs/dqn/acrobot dqn_acrobot Acrobot-v1
agent: dqn
config:
  env: Acrobot-v1
  steps: 300000
  seeds: 8
  eval_every: 25000
  eval_episodes: 16
variants:
  - {label: adaptive, target: adaptive, n_max: 8, decay: 0.25, decay_unit: buffer}
  - {label: n=3, target: nstep, n: 3}
  - {label: n=1, target: nstep, n: 1}
