#!/usr/bin/env bash
# One GPU session for everything that must be measured on the GPU, each part time-boxed.
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/device.txt"; date -u >> "$OUT/device.txt"
timeout ${T_TARGETS:-100} python benchmarks/bench_targets.py --out "$OUT/targets" --repeats 5 ${TARGET_ARGS:-} > "$OUT/targets.log" 2>&1; echo "targets rc=$?"
timeout ${T_DQN:-170} python benchmarks/bench_dqn.py --out "$OUT/dqn" --envs ${DQN_ENVS:-CartPole-v1,Breakout-MinAtar} --targets ${DQN_TARGETS:-reference,n1,n1-plain,adaptive,retrace} > "$OUT/dqn.log" 2>&1; echo "dqn rc=$?"
timeout ${T_SAC:-260} python benchmarks/bench_sac.py --out "$OUT/sac" --steps ${SAC_STEPS:-100000} --skip seeds,updates > "$OUT/sac.log" 2>&1; echo "sac rc=$?"
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
grep -h "^|" "$OUT"/*.log | head -80
