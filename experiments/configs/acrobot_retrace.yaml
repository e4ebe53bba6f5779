# DQN on Acrobot-v1 with the Retrace target (trace length 8 = adaptive's n_max, lambda 1;
# epsilon-greedy pi and mu, mu from the buffer), 8 seeds in one program: acrobot.yaml's settings,
# its own program (Retrace is a different program from the n-step variants), the same seeds' keys.
# Regenerate: python experiments/sweep.py experiments/configs/acrobot_retrace.yaml --out runs/dqn/acrobot_retrace
#   then: python experiments/collect.py runs/dqn/acrobot_retrace dqn_acrobot Acrobot-v1 retrace
agent: dqn
config:
  env: Acrobot-v1
  steps: 300000
  seeds: 8
  eval_every: 25000
  eval_episodes: 16
variants:
  - {label: retrace, target: retrace, trace_length: 8}
