# SAC on MJX humanoid: adaptive n (one setting for all tasks) vs fixed n in {1, 2, 4, 8, 16}, 8 seeds each,
# in TWO programs of 24 rows (48 rows of humanoid's replay need ~96 GiB,
# more than one GPU holds): this file and sac_humanoid_long_n.yaml. Retrace is a different program: sac_humanoid_retrace.yaml.
# Regenerate: python experiments/sweep.py experiments/configs/sac_humanoid.yaml --out runs/sac/humanoid
#   then: python experiments/collect.py runs/sac/humanoid sac humanoid short_n
# brax's SAC configuration (128 envs, batch 512, 64 updates per iteration, lr 6e-4, normalised obs).
agent: sac
config:
  env: humanoid
  steps: 1024000  # 8 chunks of 128k steps (1000 iterations x 128 envs)
  seeds: 8
  num_envs: 128
  batch_size: 512
  updates_per_iter: 64
  lr: 0.0006
  gamma: 0.99
  eval_every: 128000
  eval_lockstep: true  # eval episodes ride in the training env step (one batched MJX call); see docs/sac.md
  eval_episodes: 16
  checkpoint_every: 2
variants:
  - {label: adaptive, target: adaptive, n_max: 32, decay: 100000, decay_unit: updates}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
