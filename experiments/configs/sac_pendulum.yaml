# SAC on gymnax Pendulum-v1 (the SAC issue's quick check: mean evaluation return >= -200 within
# 20k env steps for most seeds): adaptive n against fixed n in {1, 2, 4, 8, 16} (n = 1 is the
# original SAC target), 8 seeds each, all 48 rows in one compiled program; Retrace is its own
# program, sac_pendulum_retrace.yaml. Small sizes for a CPU: 4 envs, UTD 1 (4 updates per iteration), batch 128,
# 64 hidden units, lr 1e-3, 1,000 uniform warm-up steps, every transition kept.
# Regenerate: python experiments/sweep.py experiments/configs/sac_pendulum.yaml --out runs/sac/pendulum
#   then: python experiments/collect.py runs/sac/pendulum sac_pendulum Pendulum-v1
agent: sac
config:
  env: Pendulum-v1
  steps: 20000
  seeds: 8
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
  - {label: n=1, target: nstep, n: 1}
  - {label: adaptive, target: adaptive, n_max: 8, decay: 0.25, decay_unit: buffer}
  - {label: n=2, target: nstep, n: 2}
  - {label: n=4, target: nstep, n: 4}
  - {label: n=8, target: nstep, n: 8}
  - {label: n=16, target: nstep, n: 16}
