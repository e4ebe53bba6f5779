#!/usr/bin/env bash
# GPU session 3: the MinAtar comparison (adaptive, n=3, n=1; 8 seeds; one program per game).
set -u
FINAL_OUT=$OUT; OUT=/tmp/res; rm -rf $OUT; mkdir -p $OUT
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
STEPS=${STEPS:-1000000}
for g in ${GAMES:-breakout asterix freeway spaceinvaders seaquest}; do
  RES=""; [ -f "/tmp/minatar/$g/config.json" ] && RES=--resume
  timeout "${GAME_TIMEOUT:-110}" python experiments/sweep.py "experiments/configs/minatar_$g.yaml" --out "/tmp/minatar/$g" --steps "$STEPS" $RES > "$OUT/$g.log" 2>&1
  echo "$g rc=$?"; mkdir -p "$OUT/$g"; cp /tmp/minatar/$g/{metrics.csv,summary.json,config.json} "$OUT/$g/" 2>/dev/null
done
tail -n 3 "$OUT"/*.log
tar czf "$FINAL_OUT/results.tgz" -C /tmp/res .
