# Soft against plain n-step targets on ant, inside ONE program (session 38 made soft_nstep per-row
# data, so the two kinds of row share a program).
# Session 38 compared soft and plain only across programs (sac_ant_soft_nstep.yaml against
# sac_ant_decay.yaml, sac_ant_age_probe.yaml and ant's cell), where rows of the same arithmetic on
# the same keys ended up to about 300 apart (n = 1: 1,340, 1,327, 1,079, 1,376; docs/sac.md, "Ant:
# rolled ages and the soft n-step target"). Two readings rest on that: soft made n = 16 far worse
# (198 against 748, -550 +- 95 across programs), and soft helped adaptive at d = 6.25k (+469 against
# the decay cell, +305 against the age probe, the second no more than the programs' spread).
# Here each of them runs plain and soft in one program on ant's keys: 8 seeds x {adaptive d =
# 6.25k updates (n_max 32), plain and soft; n = 16, plain and soft; n = 1 (soft changes nothing);
# n = 2}, 48 rows, 256k steps, a 262,144-transition replay that 256k steps never wrap.
# Regenerate: python experiments/sweep.py experiments/configs/sac_ant_soft_vs_plain.yaml --out runs/sac/ant_soft_vs_plain
#   then: python experiments/collect.py runs/sac/ant_soft_vs_plain sac_soft_vs_plain ant
# brax's SAC configuration (128 envs, batch 512, 64 updates per iteration, lr 6e-4, normalised obs).
agent: sac
config:
  env: ant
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
  - {label: adaptive d=6.25k, target: adaptive, n_max: 32, decay: 6250, decay_unit: updates}
  - {label: adaptive d=6.25k soft, target: adaptive, n_max: 32, decay: 6250, decay_unit: updates, soft_nstep: true}
  - {label: n=16, target: nstep, n: 16}
  - {label: n=16 soft, target: nstep, n: 16, soft_nstep: true}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
