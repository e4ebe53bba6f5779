# The project's speed target: halfcheetah past 10,000 at 1M steps, 8 seeds in one program, on one GPU.
# Adaptive n only (n_max 32, d = 1e5 updates), brax's SAC configuration, evaluations in lockstep
# (free on MJX), 4 evaluation points plus the final policy.
# Regenerate: python experiments/sweep.py experiments/configs/sac_halfcheetah_8seeds.yaml --out runs/sac/halfcheetah_8seeds
#   then: python experiments/collect.py runs/sac/halfcheetah_8seeds sac_speed halfcheetah
agent: sac
config:
  env: halfcheetah
  steps: 1024000  # 4 chunks of 256k steps (2,000 iterations x 128 envs)
  seeds: 8
  num_envs: 128
  batch_size: 512
  updates_per_iter: 64
  lr: 0.0006
  gamma: 0.99
  eval_every: 256000
  eval_lockstep: true
  eval_episodes: 16
  checkpoint_every: 2
variants:
  - {label: adaptive, target: adaptive, n_max: 32, decay: 100000, decay_unit: updates}
