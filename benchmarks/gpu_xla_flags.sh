#!/usr/bin/env bash
# Hypothesis for the next GPU call (not yet run): MJX's solver and our chunk loops are XLA while
# loops and conds; on a GPU each trip of a data-dependent while loop, and each cond, copies its
# predicate to the host. XLA can keep them on the device inside CUDA-graph command buffers
# (WHILE / CONDITIONAL command types). This times the same rows under each XLA_FLAGS setting, one
# process per setting, side by side in one call: the simulator floor and our SAC n=1 (halfcheetah,
# short), and DQN Breakout n=1 (one seed). Compare the rows of one call only.
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/device.txt"; date -u >> "$OUT/device.txt"
. benchmarks/xla_flags.sh
i=0
for flags in "" "$CB" "$CB --xla_gpu_command_buffer_scheduling_mode=CONCURRENT"; do
  i=$((i + 1)); echo "setting $i: XLA_FLAGS='$flags'" | tee -a "$OUT/settings.txt"
  XLA_FLAGS="$flags" timeout "${T_SAC:-150}" python benchmarks/bench_sac.py --out "$OUT/sac_$i" \
    --steps "${SAC_STEPS:-40000}" --num-evals 1 --order floor,ours > "$OUT/sac_$i.log" 2>&1
  echo "  sac rc=$?"
  XLA_FLAGS="$flags" timeout "${T_DQN:-60}" python benchmarks/bench_dqn.py --out "$OUT/dqn_$i" \
    --envs Breakout-MinAtar --targets n1 --seeds 1 > "$OUT/dqn_$i.log" 2>&1
  echo "  dqn rc=$?"
done
grep -h "steps_per_s\|run s\|sps" "$OUT"/*.log | cut -c1-200 | tail -n 30
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
