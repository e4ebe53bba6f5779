# SAC on MJX humanoid at 256k steps: adaptive n (one setting for all tasks) vs fixed n in {1, 2, 4, 8, 16},
# 8 seeds each, all 48 rows in ONE compiled program. The same runs as the first 256k steps of
# sac_humanoid.yaml + sac_humanoid_long_n.yaml (the 1M files, two programs of 24 rows because 48 rows of
# a 1M-transition replay need ~96 GiB), except that the replay holds 262,144 transitions
# (2,048 per lane): 256k steps write 2,000 per lane, so it never wraps, as the 1M replay never
# does within 256k steps, and every sample, age and target is what the 1M files give there.
# The other tasks' 256k cells are their 1M files with --set steps=256000.
# Retrace is a different program: sac_humanoid_retrace.yaml (run it with --set steps=256000).
# Regenerate: python experiments/sweep.py experiments/configs/sac_humanoid_256k.yaml --out runs/sac/humanoid_256k
#   then: python experiments/collect.py runs/sac/humanoid_256k sac humanoid
# brax's SAC configuration (128 envs, batch 512, 64 updates per iteration, lr 6e-4, normalised obs).
agent: sac
config:
  env: humanoid
  steps: 256000  # 2 chunks of 128k steps (1000 iterations x 128 envs)
  buffer_size: 262144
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
  - {label: n=4, target: nstep, n: 4}
  - {label: n=8, target: nstep, n: 8}
  - {label: n=16, target: nstep, n: 16}
