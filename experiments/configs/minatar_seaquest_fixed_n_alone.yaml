# Seaquest-MinAtar, each fixed n in a program of its own on the CPU: does n = 3's slow start (docs/dqn.md)
# also show alone, and where between n = 1 and n = 3 does it begin? 1 seed, 500k steps, exploration over
# the first 100k steps, an evaluation every 100k (the settings of the session-14 runs of n = 3 and n = 1).
# The CPU runs in docs/dqn.md each ran one seed (--seeds 1); the file's 8 seeds are the full cell.
# Regenerate one variant (n=1, n=2 or n=3; --set seed=7001 for the second seed):
#   python experiments/sweep.py experiments/configs/minatar_seaquest_fixed_n_alone.yaml --only n=2 --seeds 1 --out runs/seaquest_n2_cpu
#   then: python experiments/collect.py runs/seaquest_n2_cpu dqn_seaquest_alone_cpu Seaquest-MinAtar n2
#   (a seed 7001 run goes to the part n2_seed7001 etc.: make results pools a variant's seeds across parts)
agent: dqn
config:
  env: Seaquest-MinAtar
  steps: 500000
  seeds: 8
  seed: 7000
  num_envs: 10
  buffer_size: 100000
  batch_size: 128
  lr: 0.00025
  updates_per_iter: 1
  learning_starts: 5000
  target_update_every: 10000
  epsilon_start: 1.0
  epsilon_end: 0.1
  epsilon_fraction: 0.2
  eval_every: 100000
  eval_episodes: 16
  eval_epsilon: 0.0
  gamma: 0.99
  conv_impl: matmul
  checkpoint_every: 0
variants:
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
  - {label: n=3, target: nstep, n: 3}
