# Adaptive n's decay d on halfcheetah at brax's update-to-data ratio (0.5 updates per env step).
# The paper's d = 1e5 counts learner updates with one update per env step (Gym SAC), so 1e5
# updates is 1e5 env steps there and 2e5 here: in the 48-row cell (sac_halfcheetah.yaml, session
# 17) adaptive's mean n stayed above 4 for 512k steps and it trailed n = 1 by 2.3 SEs in AUC.
# This cell asks whether d = 5e4 updates (the paper's d in env steps) or 2.5e4 closes that gap:
# 8 seeds x {d = 25k, d = 50k} (n_max 32), one program; compare with sac_halfcheetah.yaml's rows.
# Regenerate: python experiments/sweep.py experiments/configs/sac_halfcheetah_decay.yaml --out runs/sac/halfcheetah_decay
#   then: python experiments/collect.py runs/sac/halfcheetah_decay sac_decay halfcheetah
agent: sac
config:
  env: halfcheetah
  steps: 1024000  # 8 chunks of 128k steps, as sac_halfcheetah.yaml
  seeds: 8
  num_envs: 128
  batch_size: 512
  updates_per_iter: 64
  lr: 0.0006
  gamma: 0.99
  eval_every: 128000
  eval_lockstep: true
  eval_episodes: 16
  checkpoint_every: 2
variants:
  - {label: adaptive d=25k, target: adaptive, n_max: 32, decay: 25000, decay_unit: updates}
  - {label: adaptive d=50k, target: adaptive, n_max: 32, decay: 50000, decay_unit: updates}
