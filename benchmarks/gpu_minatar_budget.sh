#!/usr/bin/env bash
# The five MinAtar cells (experiments/configs/minatar_<game>.yaml: 8 seeds x {adaptive, n=3, n=1},
# one program per game) one after another at one budget of STEPS env steps per seed, in ONE
# background process that outlives the call while the machine stays warm; each call waits up to
# WAIT seconds on it and brings back every game's metrics so far (a repeated call on the warm
# machine waits on the same process: nothing recompiles, nothing restarts).
#   STEPS=1000000 WAIT=560 bash benchmarks/gpu_minatar_budget.sh     # after the prefix
# Exploration anneals over EPS_STEPS env steps (default 100k, Young & Tian's schedule and that of
# the 5M configs), whatever STEPS is. Checkpoints are off (a 24-row checkpoint is 1.9-4.6 GB).
# Then, here: unpack minatar_budget.tgz into DIR and run, per game,
#   python experiments/collect.py DIR/minatar_<game> minatar <Game>-MinAtar
set -u
FINAL_OUT=$OUT; RES=/tmp/res_budget; rm -rf $RES; mkdir -p $RES
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
STEPS=${STEPS:-1000000}; GAMES=${GAMES:-breakout seaquest freeway spaceinvaders asterix}
FRAC=$(python -c "print(min(1.0, ${EPS_STEPS:-100000} / $STEPS))")
BG=/tmp/runs/budget_$STEPS; mkdir -p /tmp/runs "$BG"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$RES/device.txt"; date -u >> "$RES/device.txt"
if [ -f "$BG/pid" ] && kill -0 "$(cat "$BG/pid")" 2>/dev/null; then
  echo "waiting on the running games (pid $(cat "$BG/pid"))"
elif [ -f "$BG/done" ]; then
  echo "finished earlier"
else
  echo "starting: $GAMES at $STEPS steps, epsilon_fraction $FRAC"
  setsid nohup bash -c 'for g in '"$GAMES"'; do
      [ -f '"$BG"'/$g.rc ] && continue
      python experiments/sweep.py experiments/configs/minatar_$g.yaml --out /tmp/runs/minatar_$g --overwrite \
        --steps '"$STEPS"' --set checkpoint_every=0 --set epsilon_fraction='"$FRAC"' > '"$BG"'/$g.log 2>&1
      echo $? > '"$BG"'/$g.rc
    done; touch '"$BG"'/done' > /dev/null 2>&1 < /dev/null &
  echo $! > "$BG/pid"
fi
END=$(( $(date +%s) + ${WAIT:-560} ))
while [ ! -f "$BG/done" ] && [ "$(date +%s)" -lt "$END" ]; do sleep 5; done
for g in $GAMES; do
  rc=$(cat "$BG/$g.rc" 2>/dev/null || echo running)
  echo "== $g: $rc"; [ -f "$BG/$g.log" ] && grep -v "^\s*$" "$BG/$g.log" | tail -n 3 | cut -c1-300
  mkdir -p "$RES/minatar_$g"; cp "$BG/$g.log" "$RES/minatar_$g.log" 2>/dev/null
  cp /tmp/runs/minatar_$g/{metrics.csv,summary.json,config.json} "$RES/minatar_$g/" 2>/dev/null
done
tar czf "$FINAL_OUT/minatar_budget.tgz" -C "$RES" .
