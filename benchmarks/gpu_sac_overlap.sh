#!/usr/bin/env bash
# SAC with its updates beside the env step (SACConfig.overlap_updates) against the same run with
# the updates after it and the simulator alone, in one process per XLA_FLAGS setting (~5 minutes
# each on an H100). halfcheetah, brax's configuration, 256k steps in two chunks: the first chunk
# (1,000 iterations, no sequential evaluation) gives the rate; compare rows of one process.
#
# Why two settings: XLA runs a computation's thunks from one host thread, and MJX's solver loops
# are data-dependent while loops whose predicates the host waits for. Updates on a second stream
# can only overlap those waits if they are already queued, so the second setting also turns on
# CUDA-graph command buffers (one launch for a whole update loop, and while loops kept on the
# device where XLA can).
#   SETTINGS="stream" bash benchmarks/gpu_sac_overlap.sh   # one setting only ("none": no XLA_FLAGS)
# The overlap row's updates carry no stream annotation unless bench_sac's part is overlap_stream
# (SACConfig.update_stream=1): the annotation aborted XLA's GPU compiler on jax 0.11.2 (session 9).
#   ORDER=ours TAG=_base ...   # other parts into sac_<setting>_base (a second call does not overwrite the first)
#   T_SEEDS=300 ... adds 1 vs 8 seeds (lockstep evaluation) at the end
set -u
M=$OUT/overlap; mkdir -p "$M"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$M/device.txt"; date -u >> "$M/device.txt"
. benchmarks/xla_flags.sh  # CB, STREAM
for setting in ${SETTINGS:-stream stream+cb}; do
  case $setting in
    none) flags="" ;;
    stream) flags="$STREAM" ;;
    stream+cb) flags="$STREAM $CB" ;;
    *) echo "unknown setting $setting"; exit 2 ;;
  esac
  echo "setting $setting: XLA_FLAGS='$flags'" | tee -a "$M/settings.txt"
  XLA_FLAGS="$flags" timeout "${T_OVERLAP:-330}" python benchmarks/bench_sac.py --out "$M/sac_$setting${TAG:-}" \
    --order "${ORDER:-floor,overlap,ours}" --steps 256000 --num-evals 2 > "$M/sac_$setting${TAG:-}.log" 2>&1
  echo "  rc=$?"; grep -E "^\||chunk|compiled|Error" "$M/sac_$setting${TAG:-}.log" | tail -n 16 | cut -c1-300
done
if [ "${T_SEEDS:-0}" -gt 0 ]; then
  timeout "$T_SEEDS" python benchmarks/bench_sac.py --out "$M/seeds" --order seeds --seed-steps 256000 \
    > "$M/seeds.log" 2>&1
  echo "seeds rc=$?"; grep -E "^\||chunk" "$M/seeds.log" | tail -n 12 | cut -c1-300
fi
