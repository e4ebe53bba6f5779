"""Copy the small files of a finished run (metrics.csv, summary.json, config.json) into
docs/results/<suite>/<task>/ so the results table can be rebuilt without rerunning.

    python experiments/collect.py runs/minatar/breakout minatar Breakout-MinAtar   # TASK: the env id
    python experiments/collect.py runs/sac/hopper_retrace sac hopper retrace   # a second program
    python experiments/collect.py runs/seaquest_probe_cpu_6002 minatar_shuffled_age_cpu Seaquest-MinAtar seeds6002

A fourth argument PART puts the run in ``<task>/<part>/``: a task whose variants ran as several
programs (Retrace is its own; more seeds of a cell, run later, are another) keeps one subdirectory
per program, and ``make results`` merges their variants and pools a variant's seeds across them
(a seed of one variant in two programs is an error).

TASK must be the run's env (config.json's ``env``), so that a misspelt TASK does not become a
second task of the suite, its seeds counted twice in the aggregate; ``--any-task-name`` allows
another name. Collecting over a task that already holds a run of *another* cell is refused (exit 2, nothing
copied) unless ``--overwrite`` says so. A rerun of the same cell (the same agent, variants and
config.json fields, up to those a resume may change: ``--out``, ``--keep``, ...) replaces it, as
the "Regenerate" lines of ``experiments/configs/*.yaml`` expect.
``--results DIR`` collects elsewhere than the committed ``docs/results`` (``make_results.py
--results DIR`` reads it), for trying this on a run of your own.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cell(run_dir: Path):
    """What makes a run the run of its cell: agent, variants, window and the config fields a resume
    may not change (``run.RESUME_MAY_CHANGE``); None without a readable config.json."""
    from anstep_jax.run import RESUME_MAY_CHANGE

    try:
        record = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        return None
    config = {k: v for k, v in record.get("config", {}).items() if k not in RESUME_MAY_CHANGE}
    return record.get("agent"), config, record.get("variants"), record.get("window")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("suite")
    ap.add_argument("task")
    ap.add_argument("part", nargs="?")
    ap.add_argument("--results", help="where the suites live (default: the repository's docs/results)")
    ap.add_argument("--overwrite", action="store_true", help="replace a different run already collected there")
    ap.add_argument("--any-task-name", action="store_true",
                    help="collect under a TASK other than the run's env (by default they must match, so "
                         "that a misspelt TASK does not become a second task of the suite)")
    args = ap.parse_args(argv)
    run_dir = Path(args.run_dir)
    for name in [args.suite, args.task] + ([args.part] if args.part is not None else []):
        if not name or name in (".", "..") or "/" in name or "\\" in name:
            print(f"collect: error: SUITE, TASK and PART must be plain names, got {name!r}", file=sys.stderr)
            return 2
    if not (run_dir / "metrics.csv").is_file():
        print(f"collect: error: {run_dir} has no metrics.csv", file=sys.stderr)
        return 2
    cell = _cell(run_dir)
    env = cell[1].get("env") if cell is not None else None
    if isinstance(env, str) and args.task != env and not args.any_task_name:
        print(f"collect: error: TASK {args.task!r} is not the run's env {env!r} (config.json); "
              "name the env, or pass --any-task-name", file=sys.stderr)
        return 2
    root = Path(args.results) if args.results else ROOT / "docs" / "results"
    dest = root / args.suite / args.task
    blocking = next((p for p in [dest, *dest.parents] if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        print(f"collect: error: {blocking} is a file, not a directory", file=sys.stderr)
        return 2
    if args.part is not None:
        dest = dest / args.part
    held = dest / "metrics.csv"
    if (held.is_file() and not args.overwrite and not filecmp.cmp(held, run_dir / "metrics.csv", shallow=False)
            and (_cell(dest) is None or _cell(dest) != _cell(run_dir))):
        print(f"collect: error: {dest} already holds a run of another cell (its config.json differs); "
              "--overwrite replaces it (git keeps a committed one), or collect under another "
              "SUITE/TASK/PART", file=sys.stderr)
        return 2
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
