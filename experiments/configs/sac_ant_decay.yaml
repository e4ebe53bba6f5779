# Adaptive n's decay d on ant at 256k steps, where adaptive (d = 1e5 updates) came last of the seven
# targets (725 against n = 1's 1,340, 7.2 paired SEs; sac_ant.yaml --set steps=256000, session 34).
# n(p) = round(n_max * exp(-ln(n_max) * min(1, p / d))) reaches 1 at age d. At brax's update-to-data
# ratio (0.5 updates per env step) 256k steps are ~128k updates, so with d = 1e5 nearly every sample
# keeps n > 1 for the whole run (mean effective n 13.7, then 8.9). This cell asks whether a shorter
# d closes the gap to n = 1, as the long-n-early explanation predicts: 8 seeds x {adaptive at the
# suite's d = 1e5, d = 6.25k, 25k, 50k updates (n_max 32), n = 1, n = 2}, 48 rows in one program.
# 50k updates is the paper's d counted in env steps. The suite's setting and the two best fixed n
# ride along (a simulator step costs about the same for 24 rows as for 48), so the cell carries its
# own baselines: make_results' paired table (adaptive, d = 1e5, minus each) reads the d grid
# against them seed by seed, and they repeat sac_ant.yaml's rows on the same keys (GPU runs are
# not bit-identical, so the repeat also shows the run-to-run spread).
# The replay holds 262,144 transitions, which 256k steps never wrap: it trains bit for bit as the
# 1M replay (tests/test_sac.py::test_replay_sized_to_the_budget_trains_as_a_larger_one), on the same
# seeds' keys as sac_ant.yaml, so its rows pair by seed with that cell's too.
# Regenerate: python experiments/sweep.py experiments/configs/sac_ant_decay.yaml --out runs/sac/ant_decay
#   then: python experiments/collect.py runs/sac/ant_decay sac_decay ant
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
  - {label: adaptive, target: adaptive, n_max: 32, decay: 100000, decay_unit: updates}
  - {label: adaptive d=6.25k, target: adaptive, n_max: 32, decay: 6250, decay_unit: updates}
  - {label: adaptive d=25k, target: adaptive, n_max: 32, decay: 25000, decay_unit: updates}
  - {label: adaptive d=50k, target: adaptive, n_max: 32, decay: 50000, decay_unit: updates}
  - {label: n=1, target: nstep, n: 1}
  - {label: n=2, target: nstep, n: 2}
