#!/usr/bin/env bash
# Deciding measurements in one call:
#   1. issue 3's largest size: the masked-discount one-pass at B = 65536, n_max = 512 (and 1, 8)
#      (~2 minutes; run in session 7: T_TARGETS=0 skips it);
#   2. DQN beside the reference with the reference's own algorithm (n1-plain), CartPole and
#      Breakout, each row timed ROUNDS times round-robin (~7 minutes at ROUNDS=2; T_DQN=0 skips).
set -u
M=$OUT/next; mkdir -p "$M"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$M/device.txt"; date -u >> "$M/device.txt"
if [ "${T_TARGETS:-150}" -gt 0 ]; then  # T_TARGETS=0 skips the targets part (run in session 7)
  timeout "${T_TARGETS:-150}" python benchmarks/bench_targets.py --out "$M/targets" --in-scan 50 --inner 1 --warmup 1 \
    --repeats 5 --sections target --batch 4096,65536 --n-max 1,8,512 --rlax-max-n 8 > "$M/targets.log" 2>&1
  echo "targets rc=$?"; grep "^|" "$M/targets.log" | tail -n 8
fi
if [ "${T_DQN:-480}" -gt 0 ]; then  # T_DQN=0 skips the DQN part
  timeout "${T_DQN:-480}" python benchmarks/bench_dqn.py --out "$M/${DQN_TAG:-dqn}" --envs "${DQN_ENVS:-CartPole-v1,Breakout-MinAtar}" \
    --targets "${DQN_TARGETS:-reference,n1,n1-plain}" --seeds 1,16 --rounds "${ROUNDS:-2}" > "$M/${DQN_TAG:-dqn}.log" 2>&1
  echo "dqn rc=$?"; grep "^|" "$M/${DQN_TAG:-dqn}.log" | tail -n 14
fi
