"""What the progress line costs: DQN CartPole throughput with --progress on vs off.

    .venv/bin/python benchmarks/bench_progress.py               # defaults below, ~3-5 CPU minutes
    .venv/bin/python benchmarks/bench_progress.py --steps 100000 --repeats 5

Each repeat trains the same small config twice through ``anstep_jax.run.run`` (the real runner:
vmapped seeds, one jitted chunk per evaluation, metrics.csv, checkpoints), once with the progress
line off and once on, alternating which goes first.  The "on" runs use the terminal mode (line
rewritten in place plus the 1 s ticker thread), the costlier of the two modes, writing to
/dev/null.  Throughput is the runner's own steps/s, which leaves out the first chunk (compilation);
a persistent compilation cache makes every run after the first skip the compile.

Two numbers come out: the ratio of median throughputs (on / off, and the median of the per-repeat
ratios; both noisy on a shared machine, where throughput drifts by +-30% minute to minute), and
the host time spent inside the progress code as a fraction of the training loop's wall time (the
direct cost, which does not depend on machine noise).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import jax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=40_000)
    ap.add_argument("--eval-every", type=int, default=2_000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mode", choices=("live", "plain"), default="live",
                    help="progress mode of the 'on' runs: terminal (ticker thread) or one line per evaluation")
    ap.add_argument("--out", default="", help="write the result JSON here too")
    args = ap.parse_args()

    cache = tempfile.mkdtemp(prefix="anstep-bench-cache-")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

    from anstep_jax import run as run_lib
    from anstep_jax.agents import dqn

    base = dict(env="CartPole-v1", steps=args.steps, eval_every=args.eval_every, num_envs=10,
                buffer_size=10_000, learning_starts=1_000, seeds=args.seeds, checkpoint_every=0)
    devnull = open(os.devnull, "w")
    results = {"off": [], "on": []}
    host_frac = []
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: fills the compilation cache
        run_lib.run("dqn", dqn.DQNConfig(**base, out=f"{tmp}/warm", progress=False), dqn.make_trainer)
        for rep in range(args.repeats):
            order = ("off", "on") if rep % 2 == 0 else ("on", "off")
            for mode in order:
                config = dqn.DQNConfig(**base, out=f"{tmp}/{mode}{rep}", progress=mode == "on")
                t0 = time.time()
                s = run_lib.run("dqn", config, dqn.make_trainer, progress_stream=devnull,
                                progress_live=args.mode == "live", log=lambda m: None)
                results[mode].append(s["sps"])
                if mode == "on":
                    host_frac.append(s["progress_host_s"] / max(s["wall_s"], 1e-9))
                print(f"repeat {rep} progress {mode:3s}: {s['sps']:,.0f} env steps/s "
                      f"(wall {time.time() - t0:.1f} s, progress host time {s['progress_host_s']})",
                      file=sys.stderr)
    med_on, med_off = statistics.median(results["on"]), statistics.median(results["off"])
    out = dict(
        date=datetime.date.today().isoformat(),
        device=", ".join(d.device_kind for d in jax.devices()),
        cpu_count=os.cpu_count(),
        python=platform.python_version(),
        jax=jax.__version__,
        config=base,
        mode=args.mode,
        sps_on=results["on"],
        sps_off=results["off"],
        median_on=med_on,
        median_off=med_off,
        ratio_on_over_off=round(med_on / med_off, 4),
        paired_ratios=[round(a / b, 4) for a, b in zip(results["on"], results["off"], strict=True)],
        median_paired_ratio=round(statistics.median(a / b for a, b in zip(results["on"], results["off"], strict=True)), 4),
        progress_host_fraction_max=max(host_frac),
        command="benchmarks/bench_progress.py " + " ".join(sys.argv[1:]),
    )
    print(json.dumps(out, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
