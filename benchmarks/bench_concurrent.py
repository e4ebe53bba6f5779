"""Several sweep programs on one GPU at once against each alone, in one run.

The MinAtar comparison runs one program per game (24 rows: 8 seeds x {adaptive, n = 3, n = 1}),
and each is launch-bound: 240 envs, a few hundred microseconds an iteration, the GPU mostly idle
between small kernels. This asks whether running the five games as five processes at once fills
those gaps: does the whole comparison finish sooner than the games one after another?

One worker process per config compiles its program (``bench_minatar.build_program``: the real
config, chunks of ``--chunk-steps`` env steps per row, each with its greedy evaluation), runs one
untimed chunk, and waits for the others.  Then, on one shared clock:

1. each worker runs alone in its own slot of ``--alone-s`` seconds while the others wait;
2. all run together for ``--together-s`` seconds.

A worker starts a chunk only if its last chunk's time still fits the phase, so the alone slots do
not overlap; the phases are lengthened where the slowest program's chunk would not fit twice.  Reported per config: env steps/s over all rows alone and together, and for the
whole comparison (``--full-steps`` per row) the wall time one after another (the sum of each
alone) against together.  The together figure is an upper bound: it assumes every program keeps
its all-together rate to its end, though the rest speed up as the shorter ones finish.

    python benchmarks/bench_concurrent.py --out DIR                  # the five MinAtar games
    python benchmarks/bench_concurrent.py --out DIR --quick --configs experiments/configs/minatar_breakout.yaml,experiments/configs/minatar_asterix.yaml
    python benchmarks/bench_concurrent.py --out DIR --configs experiments/configs/sac_hopper.yaml,experiments/configs/sac_walker2d.yaml \
        --set episode_length=100 --chunk-steps 12800      # SAC: a lockstep chunk is one episode of all envs

For SAC at brax's settings a chunk with its lockstep evaluation is at least one episode of every
env (128k steps at 128 envs and 1,000-step episodes); ``--set episode_length=100`` keeps the cost
of an iteration and makes a chunk 100 iterations long.

Set ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` (done here for the workers): each process would
otherwise reserve 75% of the GPU's memory.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks"), str(ROOT / "experiments")]
GAMES = ["breakout", "seaquest", "freeway", "spaceinvaders", "asterix"]
DEFAULT_CONFIGS = ",".join(str(ROOT / "experiments" / "configs" / f"minatar_{g}.yaml") for g in GAMES)


def _wait_until(t: float) -> None:
    while (d := t - time.time()) > 0:
        time.sleep(min(d, 0.05))


def _run_phase(chunk_fn, state, batch, chunk_index: int, last_s: float, end: float):
    """Chunks while the last one's duration still fits before ``end``: (state, chunk_index, times)."""
    import jax

    times = []
    while time.time() + last_s < end:
        t = time.perf_counter()
        state, metrics = chunk_fn(state, batch, chunk_index)
        jax.block_until_ready(metrics)
        last_s = time.perf_counter() - t
        times.append(last_s)
        chunk_index += 1
    return state, chunk_index, times


def _overrides(a) -> dict:
    """Config fields every program gets: ``--set`` values, then the chunk as the evaluation interval."""
    from bench_minatar import QUICK

    from anstep_jax.config import parse_sets

    return {**(QUICK if a.quick else {}), **parse_sets(a.set), "eval_every": a.chunk_steps, "steps": a.chunk_steps * 10_000,
            "out": str(Path(a.out) / "unused")}


def worker(a) -> int:
    """One config: compile, report ready, follow the shared schedule, write its times."""
    import bench_minatar
    import jax

    from anstep_jax.config import load_file

    spec = load_file(a.config)
    common = _overrides(a)
    t = time.perf_counter()
    chunk_fn, state, batch, rows, spc = bench_minatar.build_program(spec, common)
    state, _ = chunk_fn(state, batch, 0)
    jax.block_until_ready(state)
    first_s = time.perf_counter() - t
    t = time.perf_counter()
    state, _ = chunk_fn(state, batch, 1)  # a second untimed chunk: the duration the phases start from
    jax.block_until_ready(state)
    last_s = time.perf_counter() - t
    sync = Path(a.sync)
    (sync / f"ready.{a.index}").write_text(str(last_s))
    while not (sync / "t0").exists():
        time.sleep(0.05)
    plan = json.loads((sync / "t0").read_text())
    t0, alone_s, together_s = plan["t0"], plan["alone_s"], plan["together_s"]
    slot_start = t0 + a.index * alone_s
    _wait_until(slot_start)
    state, c, alone = _run_phase(chunk_fn, state, batch, 2, last_s, slot_start + alone_s)
    together_start = t0 + a.workers * alone_s
    _wait_until(together_start)
    state, c, together = _run_phase(chunk_fn, state, batch, c, alone[-1] if alone else last_s,
                                    together_start + together_s)
    dev = jax.devices()[0]
    (sync / f"result.{a.index}.json").write_text(json.dumps(dict(
        config=a.config, device=f"{dev.platform}:{dev.device_kind}", rows=rows, chunk_steps=spc,
        first_chunk_s=round(first_s, 2), alone_s=alone, together_s=together)))
    return 0


def _rate(r: dict, key: str) -> float:
    ts = r[key]
    return r["rows"] * r["chunk_steps"] * len(ts) / sum(ts) if ts else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="comma list of sweep configs, one process each")
    ap.add_argument("--chunk-steps", type=int, default=50_000, help="env steps per row per chunk")
    ap.add_argument("--alone-s", type=float, default=25.0, help="seconds each program runs alone")
    ap.add_argument("--together-s", type=float, default=60.0, help="seconds all run together")
    ap.add_argument("--full-steps", type=int, default=5_000_000, help="steps per row of the full run")
    ap.add_argument("--ready-timeout", type=float, default=600.0, help="seconds to wait for every compile")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field of every program (repeatable), e.g. --set episode_length=100")
    ap.add_argument("--quick", action="store_true", help="tiny sizes for a CPU check")
    ap.add_argument("--out", required=True)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--config", help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--workers", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--sync", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        return worker(a)

    configs = [c for c in a.configs.split(",") if c]
    import sweep

    from anstep_jax.config import ConfigError, load_file

    try:
        if len(configs) < 2:
            raise ConfigError(f"--configs {a.configs!r}: give at least two")
        if a.chunk_steps <= 0 or a.alone_s <= 0 or a.together_s <= 0:
            raise ConfigError("--chunk-steps, --alone-s and --together-s must be positive")
        for c in configs:  # every config checked before any process compiles
            sweep.build(load_file(c), _overrides(a))
    except ConfigError as e:
        print(f"bench_concurrent: error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    sync = out / "sync"
    sync.mkdir(parents=True, exist_ok=True)
    for f in sync.iterdir():
        f.unlink()
    env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    procs = []
    for i, c in enumerate(configs):
        cmd = [sys.executable, __file__, "--worker", "--config", c, "--index", str(i), "--workers",
               str(len(configs)), "--sync", str(sync), "--out", str(out), "--chunk-steps", str(a.chunk_steps),
               "--alone-s", str(a.alone_s), "--together-s", str(a.together_s)] + (["--quick"] if a.quick else [])
        cmd += [x for kv in a.set for x in ("--set", kv)]
        log = open(out / f"worker{i}.log", "w")
        procs.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT))
    deadline = time.time() + a.ready_timeout
    while len(list(sync.glob("ready.*"))) < len(configs):
        if any(p.poll() not in (None, 0) for p in procs) or time.time() > deadline:
            for p in procs:
                p.kill()
            print(f"bench_concurrent: error: a worker failed or did not compile in time (logs in {out})",
                  file=sys.stderr)
            return 1
        time.sleep(0.2)
    # Phases long enough for whole chunks: a slot holds at least two of the slowest program's
    # chunks, the together phase at least two of them slowed by every program at once.
    slowest = max(float((sync / f"ready.{i}").read_text()) for i in range(len(configs)))
    alone_s = max(a.alone_s, 2.2 * slowest)
    together_s = max(a.together_s, 2.2 * slowest * len(configs))
    if (alone_s, together_s) != (a.alone_s, a.together_s):
        print(f"phases lengthened to fit whole chunks: {alone_s:.0f} s alone, {together_s:.0f} s together")
    (sync / "t0").write_text(json.dumps(dict(t0=time.time() + 1.0, alone_s=alone_s, together_s=together_s)))
    codes = [p.wait() for p in procs]
    if any(codes):
        print(f"bench_concurrent: error: worker exit codes {codes} (logs in {out})", file=sys.stderr)
        return 1
    results = [json.loads((sync / f"result.{i}.json").read_text()) for i in range(len(configs))]
    print(f"{results[0]['device']}, {time.strftime('%Y-%m-%d')}, {len(configs)} processes, "
          f"`bench_concurrent.py {' '.join(argv if argv is not None else sys.argv[1:])}`")
    print("| config | rows | env steps/s alone | together | together / alone | chunks alone, together |")
    print("|---|---|---|---|---|---|")
    seq_s = tog_s = 0.0
    for r in results:
        alone, together = _rate(r, "alone_s"), _rate(r, "together_s")
        r.update(sps_alone=round(alone, 1), sps_together=round(together, 1))
        work = a.full_steps * r["rows"]
        seq_s += work / alone
        tog_s = max(tog_s, work / together)
        print(f"| {Path(r['config']).stem} | {r['rows']} | {alone:,.0f} | {together:,.0f} | "
              f"{together / alone:.2f}x | {len(r['alone_s'])}, {len(r['together_s'])} |")
    print(f"whole comparison at {a.full_steps:,} steps per row: one after another {seq_s / 60:.1f} min, "
          f"together at most {tog_s / 60:.1f} min ({seq_s / tog_s:.2f}x), first chunks not counted")
    (out / "bench_concurrent.json").write_text(json.dumps(dict(
        results=results, sequential_min=seq_s / 60, together_max_min=tog_s / 60), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
