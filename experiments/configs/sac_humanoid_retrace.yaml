# SAC on MJX humanoid with the Retrace target (trace length 32, lambda 1), 8 seeds in one program.
# Its own file: Retrace is a different program from the n-step variants (sac_humanoid.yaml).
# Regenerate: python experiments/sweep.py experiments/configs/sac_humanoid_retrace.yaml --out runs/sac/humanoid_retrace
#   then: python experiments/collect.py runs/sac/humanoid_retrace sac humanoid retrace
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
  - {label: retrace, target: retrace, trace_length: 32}
