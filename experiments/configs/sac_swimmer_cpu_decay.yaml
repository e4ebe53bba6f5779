# SAC on MJX swimmer at the CPU budget of sac_swimmer_cpu.yaml (same config, same seeds' keys), one
# more adaptive row: d = 1e4 updates, a quarter of the run's 40k, so n shrinks with policy age within
# the run (in sac_swimmer_cpu.yaml's d = 1e5 every sample stays younger than d). A study of d beside
# the suite, as sac_halfcheetah_decay.yaml is; 8 rows, 775 s on 2 CPU cores (session 32).
# Regenerate: python experiments/sweep.py experiments/configs/sac_swimmer_cpu_decay.yaml --out runs/sac/swimmer_cpu_decay
#   then: python experiments/collect.py runs/sac/swimmer_cpu_decay sac_swimmer_cpu swimmer adaptive_d1e4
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
  - {label: adaptive d=1e4, target: adaptive, n_max: 32, decay: 10000, decay_unit: updates}
