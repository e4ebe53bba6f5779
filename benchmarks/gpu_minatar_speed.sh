#!/usr/bin/env bash
# What sets the MinAtar comparison's speed (goal: 5 games x 24 rows x 5M steps in 15 minutes):
# bench_minatar.py times the real program (Breakout, 8 seeds x {adaptive, n=3, n=1}) with
# conv_impl=xla against conv_impl=matmul in one process, once per XLA_FLAGS setting (default, then
# CUDA-graph command buffers that also hold while loops and conds). Then, if time is left, the DQN
# throughput rows with the reference side by side (T_DQN seconds; 0 skips).
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/device.txt"; date -u >> "$OUT/device.txt"
T0=$(date +%s)
. benchmarks/xla_flags.sh
i=0
for flags in "" "$CB"; do
  i=$((i + 1)); echo "setting $i: XLA_FLAGS='$flags'" | tee -a "$OUT/settings.txt"
  XLA_FLAGS="$flags" timeout "${T_MINATAR:-170}" python benchmarks/bench_minatar.py --out "$OUT/minatar_$i" \
    --chunk-steps "${CHUNK:-50000}" --chunks 2 ${MINATAR_ARGS:-} > "$OUT/minatar_$i.log" 2>&1
  echo "  rc=$? at $(( $(date +%s) - T0 )) s"; tail -n 4 "$OUT/minatar_$i.log"
done
if [ "${T_DQN:-200}" -gt 0 ]; then
  timeout "${T_DQN:-200}" python benchmarks/bench_dqn.py --out "$OUT/dqn" --envs ${DQN_ENVS:-CartPole-v1,Breakout-MinAtar} \
    --targets ${DQN_TARGETS:-reference,n1,n1-plain,adaptive} --seeds ${DQN_SEEDS:-1,16} > "$OUT/dqn.log" 2>&1
  echo "dqn rc=$? at $(( $(date +%s) - T0 )) s"; grep "^|" "$OUT/dqn.log"
fi
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
