#!/usr/bin/env bash
# SAC with its updates beside the env step (SACConfig.overlap_updates) against the same run with
# the updates after it and the simulator alone, in one process (~6 minutes on an H100), with XLA's
# stream annotation on so the overlapped updates get their own CUDA stream; then 1 vs 8 seeds
# (lockstep evaluation) if time is left. halfcheetah, brax's configuration, 256k steps in two
# chunks: the first chunk (1,000 iterations, no sequential evaluation) gives the rate.
set -u
M=$OUT/overlap; mkdir -p "$M"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$M/device.txt"; date -u >> "$M/device.txt"
XLA_FLAGS="--xla_gpu_experimental_stream_annotation=true ${XLA_FLAGS:-}" timeout "${T_OVERLAP:-400}" \
  python benchmarks/bench_sac.py --out "$M/sac" --order "${ORDER:-floor,overlap,ours}" --steps 256000 \
  --num-evals 2 > "$M/sac.log" 2>&1
echo "overlap rc=$?"; grep -E "^\||chunk|compiled|Error|error" "$M/sac.log" | tail -n 20 | cut -c1-300
if [ "${T_SEEDS:-0}" -gt 0 ]; then
  timeout "$T_SEEDS" python benchmarks/bench_sac.py --out "$M/seeds" --order seeds --seed-steps 256000 \
    > "$M/seeds.log" 2>&1
  echo "seeds rc=$?"; grep -E "^\||chunk" "$M/seeds.log" | tail -n 12 | cut -c1-300
fi
