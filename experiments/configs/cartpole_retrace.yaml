# DQN on CartPole-v1 with the Retrace target (trace length 8 = adaptive's n_max, lambda 1;
# epsilon-greedy pi and mu, mu from the buffer), 8 seeds in one program: cartpole.yaml's settings,
# its own program (Retrace is a different program from the n-step variants).
# Regenerate: python experiments/sweep.py experiments/configs/cartpole_retrace.yaml --out runs/dqn/cartpole_retrace
#   then: python experiments/collect.py runs/dqn/cartpole_retrace dqn_cartpole CartPole-v1 retrace
agent: dqn
config:
  env: CartPole-v1
  steps: 500000
  seeds: 8
  eval_every: 25000
  eval_episodes: 16
variants:
  - {label: retrace, target: retrace, trace_length: 8}
