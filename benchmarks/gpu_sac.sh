#!/usr/bin/env bash
# GPU session 2: SAC anchor (brax SAC vs ours n=1 / adaptive vs the simulator alone) on halfcheetah.
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/device.txt"; date -u >> "$OUT/device.txt"
timeout "${SAC_TIMEOUT:-560}" python benchmarks/bench_sac.py --out "$OUT/sac" ${SAC_ARGS:-} > "$OUT/sac.log" 2>&1; echo "sac rc=$?"
tail -n 30 "$OUT/sac.log"
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
