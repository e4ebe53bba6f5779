#!/usr/bin/env bash
# One call that (1) measures the 24-row MinAtar program's rate with the session-10 index barrier
# and without it (the baseline), side by side (`bench_minatar.py --field index_barrier`), then
# (2) starts all five MinAtar games at the largest budget in {5M, 4M, 3M, 2M, 1M, 500k} steps per seed
# that the measured rate fits into MINATAR_S seconds (default 1100), through
# benchmarks/gpu_minatar_budget.sh (one background process across warm calls), and waits WAIT s.
#   WAIT=420 bash benchmarks/gpu_minatar_auto.sh          # after the prefix
# GAMES (a space-separated list, default all five) picks the games. It prints the budget it chose; go on with `STEPS=<that> WAIT=560 bash
# benchmarks/gpu_minatar_budget.sh` on the warm machine until every game reports rc 0.
set -u
export PYTHONUNBUFFERED=1
if [ -z "$(ls /tmp/runs/budget_*/pid 2>/dev/null)" ]; then
  timeout 200 python benchmarks/bench_minatar.py --field index_barrier --values on,off \
    --chunk-steps 50000 --chunks 2 --out $OUT/minatar_barrier > $OUT/minatar_barrier.log 2>&1
  echo "bench rc=$?"; tail -n 4 $OUT/minatar_barrier.log
  NGAMES=$(echo ${GAMES:-breakout seaquest freeway spaceinvaders asterix} | wc -w)
  STEPS=$(python - "$OUT/minatar_barrier/bench_minatar.json" "${MINATAR_S:-1100}" "$NGAMES" <<'PY'
import json, sys
rows = {r["value"]: r for r in json.load(open(sys.argv[1]))["rows"]}
rate, budget, games = rows["on"]["sps_all_rows"], float(sys.argv[2]), int(sys.argv[3])
fits = [s for s in (5_000_000, 4_000_000, 3_000_000, 2_000_000, 1_000_000, 500_000)
        if games * (30 + rows["on"]["rows"] * s / rate) <= budget]
print(fits[0] if fits else 500_000)
PY
  ) || STEPS=500000
else
  STEPS=$(basename "$(dirname "$(ls /tmp/runs/budget_*/pid | head -n 1)")" | sed 's/budget_//')
fi
echo "== MinAtar budget: STEPS=$STEPS per seed"
STEPS=$STEPS WAIT=${WAIT:-420} bash benchmarks/gpu_minatar_budget.sh
