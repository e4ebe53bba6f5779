"""Copy the small files of a finished run (metrics.csv, summary.json, config.json) into
docs/results/<suite>/<task>/ so the results table can be rebuilt without rerunning.

    python experiments/collect.py runs/minatar/breakout minatar breakout
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 3:
        print("usage: collect.py RUN_DIR SUITE TASK", file=sys.stderr)
        return 2
    run_dir, suite, task = Path(argv[0]), argv[1], argv[2]
    if not (run_dir / "metrics.csv").is_file():
        print(f"collect: error: {run_dir} has no metrics.csv", file=sys.stderr)
        return 2
    dest = ROOT / "docs" / "results" / suite / task
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("metrics.csv", "summary.json", "config.json"):
        if (run_dir / name).exists():
            shutil.copy2(run_dir / name, dest / name)
    print(f"copied {run_dir} -> {dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
