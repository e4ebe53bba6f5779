# SAC on Pendulum-v1: adaptive n (n_max 8) over a grid of decays d, beside fixed n = 1, 2, 4, on 8
# fresh seeds (seed 2000; sac_pendulum.yaml's seeds start at 0); all 56 rows in one compiled program
# (n and d are data). The SAC counterpart of acrobot_decay_grid.yaml: does any d beat the best fixed
# n here? d is in updates (the paper's unit); the run makes 20k updates and keeps every transition,
# so d = 250 gives n = 1 to nearly all of the buffer and d = 16,000 keeps n long for most of it.
# The sizes are sac_pendulum.yaml's (a CPU run: 173 s on 2 cores, session 32).
# Regenerate: python experiments/sweep.py experiments/configs/sac_pendulum_decay_grid.yaml --out runs/sac/pendulum_decay_grid
#   then: python experiments/collect.py runs/sac/pendulum_decay_grid sac_pendulum_decay_grid Pendulum-v1
agent: sac
config:
  env: Pendulum-v1
  steps: 20000
  seeds: 8
  seed: 2000
  num_envs: 4
  updates_per_iter: 4
  batch_size: 128
  hidden: 64
  lr: 0.001
  learning_starts: 1000
  buffer_size: 20000
  eval_every: 2000
  eval_episodes: 8
variants:
  - {label: adaptive d=250, target: adaptive, n_max: 8, decay: 250, decay_unit: updates}
  - {label: adaptive d=1000, target: adaptive, n_max: 8, decay: 1000, decay_unit: updates}
  - {label: adaptive d=4000, target: adaptive, n_max: 8, decay: 4000, decay_unit: updates}
  - {label: adaptive d=16000, target: adaptive, n_max: 8, decay: 16000, decay_unit: updates}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
  - {label: n=4, target: nstep, n: 4}
