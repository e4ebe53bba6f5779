# SAC on MJX swimmer at the CPU budget of sac_swimmer_cpu.yaml (same config, same seeds' keys), the
# suite's seventh target: Retrace (trace length 32, lambda 1), 8 seeds in one program. Its own file:
# Retrace is a different program from the n-step variants. 6,475 s on 2 CPU cores (session 33), 8.4x
# the 8-row sac_swimmer_cpu_decay.yaml on the same machine: Retrace's O(n) shows on a CPU.
# Regenerate: python experiments/sweep.py experiments/configs/sac_swimmer_cpu_retrace.yaml --out runs/sac/swimmer_cpu_retrace
#   then: python experiments/collect.py runs/sac/swimmer_cpu_retrace sac_swimmer_cpu swimmer retrace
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
  - {label: retrace, target: retrace, trace_length: 32}
