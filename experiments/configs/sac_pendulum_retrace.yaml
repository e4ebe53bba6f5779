# SAC on gymnax Pendulum-v1 with the Retrace target (trace length 32, the SAC issue's default;
# lambda 1), 8 seeds in one program: sac_pendulum.yaml's settings, its own program.
# Regenerate: python experiments/sweep.py experiments/configs/sac_pendulum_retrace.yaml --out runs/sac/pendulum_retrace
#   then: python experiments/collect.py runs/sac/pendulum_retrace sac_pendulum Pendulum-v1 retrace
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
  - {label: retrace, target: retrace, trace_length: 32}
