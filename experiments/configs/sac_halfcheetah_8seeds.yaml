# The project's speed target: halfcheetah past 10,000 at 1M steps, 8 seeds in one program, on one GPU.
# One target per program (--only), 8 rows: adaptive (n_max 32, d = 1e5 updates) or n = 1, which ended
# the 48-row cell (sac_halfcheetah.yaml, session 17) at 9,801 against adaptive's 8,844. brax's SAC
# configuration, evaluations in lockstep (free on MJX), 4 evaluation points plus the final policy.
# Regenerate: python experiments/sweep.py experiments/configs/sac_halfcheetah_8seeds.yaml --only n=1 --out runs/sac/halfcheetah_8seeds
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
  - {label: n=1, target: nstep, n: 1}
