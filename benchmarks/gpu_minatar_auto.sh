#!/usr/bin/env bash
# One call that (1) measures the 24-row MinAtar program's rate with the session-10 index barrier
# and without it (the baseline), side by side (`bench_minatar.py --field index_barrier`), then
# (2) starts all five MinAtar games at the largest budget in {5M, 4M, 3M, 2M, 1M, 500k} steps per seed
# that the measured rate fits into MINATAR_S seconds (default 1100; if none fits, 500k for the first
# games that fit, or none: the measurement alone), through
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
  GAMES=${GAMES:-breakout seaquest freeway spaceinvaders asterix}
  # "STEPS KEEP": the largest budget that fits all the games, else 500k for as many as fit (KEEP
  # may be 0: the measurement alone).
  read -r STEPS KEEP < <(python - "$OUT/minatar_barrier/bench_minatar.json" "${MINATAR_S:-1100}" \
      "$(echo $GAMES | wc -w)" <<'PY'
import json, sys
rows = {r["value"]: r for r in json.load(open(sys.argv[1]))["rows"]}
rate, budget, games = rows["on"]["sps_all_rows"], float(sys.argv[2]), int(sys.argv[3])
per_game = lambda s: 30 + rows["on"]["rows"] * s / rate
fits = [s for s in (5_000_000, 4_000_000, 3_000_000, 2_000_000, 1_000_000, 500_000)
        if games * per_game(s) <= budget]
if fits:
    print(fits[0], games)
else:
    print(500_000, min(games, int(budget // per_game(500_000))))
PY
  ) || { STEPS=500000; KEEP=0; }
  if [ "${KEEP:-0}" -lt 1 ]; then echo "== MinAtar: no game fits MINATAR_S=${MINATAR_S:-1100} s; measurement only"; exit 0; fi
  export GAMES=$(echo $GAMES | cut -d' ' -f1-"$KEEP")
else
  STEPS=$(basename "$(dirname "$(ls /tmp/runs/budget_*/pid | head -n 1)")" | sed 's/budget_//')
fi
echo "== MinAtar budget: STEPS=$STEPS per seed"
STEPS=$STEPS WAIT=${WAIT:-420} bash benchmarks/gpu_minatar_budget.sh
