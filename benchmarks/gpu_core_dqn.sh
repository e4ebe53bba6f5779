#!/usr/bin/env bash
# GPU session 1: kernel benchmark, DQN throughput, a MinAtar throughput probe. Writes under $OUT.
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/device.txt"; date -u >> "$OUT/device.txt"
timeout 170 python benchmarks/bench_targets.py --out "$OUT/targets" > "$OUT/targets.log" 2>&1; echo "targets rc=$?"
timeout 300 python benchmarks/bench_dqn.py --out "$OUT/dqn" --targets n1,adaptive,retrace > "$OUT/dqn.log" 2>&1; echo "dqn rc=$?"
timeout 100 python experiments/sweep.py experiments/configs/minatar_breakout.yaml --out /tmp/probe --steps 300000 > "$OUT/probe.log" 2>&1; echo "probe rc=$?"
cp /tmp/probe/metrics.csv "$OUT/probe_metrics.csv" 2>/dev/null; cp /tmp/probe/summary.json "$OUT/probe_summary.json" 2>/dev/null
tail -n 25 "$OUT"/*.log
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
