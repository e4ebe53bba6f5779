#!/usr/bin/env bash
# One experiment cell on the GPU, resumable across warm calls:
#   CELL=sac_halfcheetah CELL_TIMEOUT=540 bash benchmarks/gpu_cell.sh [extra sweep.py args]
# is gpu_cells.sh's queue of one cell (CELLS=$CELL): the sweep of experiments/configs/$CELL.yaml
# runs in a background process that outlives the call while the machine stays warm; this call and
# every later one (the same command) wait up to CELL_TIMEOUT seconds and bring back what the cell
# has so far under $OUT/$CELL/ (metrics.csv, summary.json, config.json, sweep.log, rc.txt). A cell
# longer than one call neither recompiles nor depends on where its last checkpoint fell; if the
# process is gone unfinished, the next call resumes it from the last checkpoint. (CELL_BACKGROUND,
# which chose this behaviour before session 32, is no longer needed: it is always so.)
set -u
: "${CELL:?CELL must name an experiments/configs/<cell>.yaml}"
CELLS=$CELL exec bash "$(dirname "$0")/gpu_cells.sh" "$@"
