#!/usr/bin/env bash
# Everything one 10-minute GPU call can hold, for sessions that may get only one machine start.
# Phase 1 (timed, alone on the GPU): the target kernel (per call, then 50 calls inside one scan)
# and DQN throughput benchmarks and the MinAtar conv A/B (T_TARGETS / T_TARGETS_SCAN / T_CONV / T_DQN = 0 skips one).
# Phase 2 (results, side by side on the GPU, no timing claims): the five MinAtar games (8 seeds x
# {adaptive, n=3, n=1}, 5M-step schedule, cut at the deadline) and SAC halfcheetah (8 seeds x
# {adaptive, n=1}); every run keeps the evaluations it reached in metrics.csv.
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
T0=$(date +%s); END=$((T0 + ${BUDGET:-560}))
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/device.txt"; date -u >> "$OUT/device.txt"
[ "${T_TARGETS:-75}" -gt 0 ] && timeout ${T_TARGETS:-75} python benchmarks/bench_targets.py --out "$OUT/targets" --repeats 5 --sections target,add,retrace > "$OUT/targets.log" 2>&1; echo "targets rc=$? at $(( $(date +%s) - T0 )) s"
[ "${T_TARGETS_SCAN:-60}" -gt 0 ] && timeout ${T_TARGETS_SCAN:-60} python benchmarks/bench_targets.py --out "$OUT/targets_scan" --in-scan 50 --inner 1 --warmup 1 --repeats 5 --sections target > "$OUT/targets_scan.log" 2>&1; echo "targets in-scan rc=$? at $(( $(date +%s) - T0 )) s"
[ "${T_CONV:-60}" -gt 0 ] && timeout ${T_CONV:-60} python benchmarks/bench_conv.py --out "$OUT/conv" --rows 1,8,24 --channels 4 > "$OUT/conv.log" 2>&1; echo "conv rc=$? at $(( $(date +%s) - T0 )) s"
[ "${T_DQN:-150}" -gt 0 ] && timeout ${T_DQN:-150} python benchmarks/bench_dqn.py --out "$OUT/dqn" --envs ${DQN_ENVS:-CartPole-v1,Breakout-MinAtar} --targets ${DQN_TARGETS:-reference,n1,n1-plain,adaptive,retrace} > "$OUT/dqn.log" 2>&1; echo "dqn rc=$? at $(( $(date +%s) - T0 )) s"
LEFT=$((END - $(date +%s) - 15)); echo "phase 2: $LEFT s"
cell() {  # name config extra-args...
  n=$1; c=$2; shift 2
  timeout "$LEFT" python experiments/sweep.py "experiments/configs/$c.yaml" --out "/tmp/runs/$n" "$@" > "$OUT/$n.log" 2>&1
  echo "$n rc=$?"; mkdir -p "$OUT/$n"; cp /tmp/runs/$n/{metrics.csv,summary.json,config.json} "$OUT/$n/" 2>/dev/null
}
for g in ${GAMES-breakout asterix freeway spaceinvaders seaquest}; do cell "minatar_$g" "minatar_$g" & done
[ -n "${SAC_CELL-1}" ] && cell sac_halfcheetah sac_halfcheetah --only adaptive,n=1 --steps 1000000 &
wait
nvidia-smi --query-gpu=memory.used --format=csv,noheader >> "$OUT/device.txt"; echo "done at $(( $(date +%s) - T0 )) s"
tail -n 2 "$OUT"/*.log | cut -c1-300
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
