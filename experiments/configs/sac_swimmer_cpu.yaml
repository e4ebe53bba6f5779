# SAC on MJX swimmer at a CPU budget: what two CPU cores can show of the swimmer cell while no GPU
# comes (sac_swimmer.yaml is the full cell: 128 envs, 1M steps, 48 rows). Adaptive n with the one
# setting used for every task (n_max 32, d = 1e5 updates) against fixed n = 1, 2, 4, 8, 16; 8 seeds
# each, 48 rows in one compiled program. Scaled down from brax's configuration: 16 envs, batch 256,
# 8 updates per iteration (the same update-to-data ratio, 0.5), 80k steps per seed. At 40k updates
# in all every sample's age stays under d, so adaptive n stays long (mean effective n 30 falling
# to 18): this cell asks whether that beats the fixed n beside it, not whether n shrinking with age
# does. On 2 CPU cores, 2026-12-19 (results: docs/sac.md, Swimmer).
# Regenerate: python experiments/sweep.py experiments/configs/sac_swimmer_cpu.yaml --out runs/sac/swimmer_cpu
#   then: python experiments/collect.py runs/sac/swimmer_cpu sac_swimmer_cpu swimmer
# As committed, two programs on the same seeds' keys: --only adaptive,n=1,n=4,n=16 collected into the
# task (9,565 s), and --only n=2,n=8 collected as part n2_n8 (4,546 s). A third program, adaptive
# with d = 1e4 updates, is sac_swimmer_cpu_decay.yaml (part adaptive_d1e4); Retrace, the seventh
# target, is sac_swimmer_cpu_retrace.yaml (part retrace).
agent: sac
config:
  env: swimmer
  steps: 80000  # 5 chunks of 16k steps (1000 iterations x 16 envs)
  seeds: 8
  num_envs: 16
  batch_size: 256
  updates_per_iter: 8
  lr: 0.0006
  gamma: 0.99
  eval_every: 16000
  eval_lockstep: true  # eval episodes ride in the training env step (one batched MJX call); see docs/sac.md
  eval_episodes: 4
  checkpoint_every: 1
variants:
  - {label: adaptive, target: adaptive, n_max: 32, decay: 100000, decay_unit: updates}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
  - {label: n=4, target: nstep, n: 4}
  - {label: n=8, target: nstep, n: 8}
  - {label: n=16, target: nstep, n: 16}
