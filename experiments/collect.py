"""Copy the small files of a finished run (metrics.csv, summary.json, config.json) into
docs/results/<suite>/<task>/ so the results table can be rebuilt without rerunning.

    python experiments/collect.py runs/minatar/breakout minatar Breakout-MinAtar   # TASK: the env id
    python experiments/collect.py runs/sac/hopper_retrace sac hopper retrace   # a second program
    python experiments/collect.py runs/seaquest_probe_cpu_6002 minatar_shuffled_age_cpu Seaquest-MinAtar seeds6002

A fourth argument PART puts the run in ``<task>/<part>/``: a task whose variants ran as several
programs (Retrace is its own; more seeds of a cell, run later, are another) keeps one subdirectory
per program, and ``make results`` merges their variants and pools a variant's seeds across them
(a seed of one variant in two programs is an error).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (3, 4):
        print("usage: collect.py RUN_DIR SUITE TASK [PART]", file=sys.stderr)
        return 2
    run_dir, suite, task = Path(argv[0]), argv[1], argv[2]
    for name in argv[1:]:
        if not name or name in (".", "..") or "/" in name or "\\" in name:
            print(f"collect: error: SUITE, TASK and PART must be plain names, got {name!r}", file=sys.stderr)
            return 2
    if not (run_dir / "metrics.csv").is_file():
        print(f"collect: error: {run_dir} has no metrics.csv", file=sys.stderr)
        return 2
    dest = ROOT / "docs" / "results" / suite / task
    if len(argv) == 4:
        dest = dest / argv[3]
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("metrics.csv", "summary.json", "config.json"):
        if (run_dir / name).exists():
            shutil.copy2(run_dir / name, dest / name)
        elif (dest / name).exists():  # a previous run's file would be read as this run's
            (dest / name).unlink()
            print(f"removed {dest / name}: {run_dir} has none (git still holds the old one)")
    print(f"copied {run_dir} -> {dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
