"""DQN throughput: our trainer at a widely used pure-JAX DQN configuration, side by side.

Configuration (PureJaxRL's DQN): 10 envs, buffer 10k, batch 128, one update per 10 env steps,
target copy every 500 env steps, lr 2.5e-4, an MLP on flattened observations.  Rows:
n = 1, n = 3, adaptive (n_max 8), Retrace (trace 8), and ``reference`` (PureJaxRL's DQN algorithm,
``benchmarks/reference_dqn.py``, in the same process), each for 1 and 16 vmapped seeds, on
CartPole-v1 (500k steps) and Breakout-MinAtar (1M steps).  Compile time is measured apart
(``lower().compile()``); run time is the compiled program on fresh keys, ``--rounds`` times per
row, round-robin over the rows of one env and seed count (the median is reported).

    python benchmarks/bench_dqn.py --out DIR            # GPU, full sizes
    python benchmarks/bench_dqn.py --out DIR --quick    # CPU, small sizes
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from anstep_jax.agents import dqn


def compile_timed(train, *args):
    """``jit(vmap(train))`` compiled for ``args``: ``(compiled, compile_s)``."""
    t = time.perf_counter()
    compiled = jax.jit(jax.vmap(train)).lower(*args).compile()
    return compiled, time.perf_counter() - t


def run_once(compiled, args):
    """One run of a compiled program: ``(outputs, run_s)``."""
    t = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t


def timing_row(seeds, steps, updates, compile_s, run_s, final, **ids) -> dict:
    """One benchmark row: throughput from the timings, the final returns' mean and min."""
    final = np.asarray(final)
    return dict(**ids, seeds=seeds, env_steps=steps, compile_s=round(compile_s, 2),
                run_s=round(run_s, 2), sps_per_seed=round(steps / run_s, 1),
                sps_total=round(steps * seeds / run_s, 1), updates=updates,
                updates_per_s=round(updates / run_s, 1),
                final_eval_mean=float(final.mean()), final_eval_min=float(final.min()))


def prepare_config(config: dqn.DQNConfig, seeds: int, window: int | None = None):
    """Our trainer for ``config`` and ``seeds``, compiled: ``(compiled, args, row)`` with
    ``row(outputs, run_s) -> dict`` (the compile time inside)."""
    trainer = dqn.make_trainer(config, window)
    keys = jax.random.split(jax.random.PRNGKey(1), seeds)
    variants = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), trainer.variant)
    compiled, compile_s = compile_timed(trainer.train, keys, variants)

    def row(out, run_s):
        _, metrics = out
        return timing_row(seeds, trainer.num_chunks * trainer.steps_per_chunk,
                          int(np.asarray(metrics["updates"])[0, -1]), compile_s, run_s,
                          np.asarray(metrics["eval_return"])[:, -1],
                          env=config.env, target=config.target, n=config.n, n_max=config.n_max)

    return compiled, (keys, variants), row


def prepare_reference(env: str, steps: int, seeds: int, learning_starts: int):
    """The same for ``reference_dqn`` (the baseline, side by side in this process)."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import reference_dqn

    train = reference_dqn.make_train(env, steps, learning_starts=learning_starts)
    args = (jax.random.split(jax.random.PRNGKey(1), seeds),)
    compiled, compile_s = compile_timed(train, *args)

    def row(metrics, run_s):
        return timing_row(seeds, steps, int(np.asarray(metrics["updates"])[0]), compile_s, run_s,
                          metrics["train_return"], env=env, target="reference (PureJaxRL's DQN)",
                          n=1, n_max=1)

    return compiled, args, row


def time_rows(prepared: dict, rounds: int) -> list[dict]:
    """Run every compiled row ``rounds`` times, round-robin (so drift of the machine falls on all
    rows alike); each row reports the median run time and every round's."""
    times = {name: [] for name in prepared}
    outs = {}
    for _ in range(rounds):
        for name, (compiled, args, _) in prepared.items():
            outs[name], dt = run_once(compiled, args)
            times[name].append(dt)
    rows = []
    for name, (_, _, row) in prepared.items():
        r = dict(label=name, **row(outs[name], float(np.median(times[name]))))
        r["run_s_rounds"] = [round(t, 2) for t in times[name]]
        rows.append(r)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="small sizes for a CPU check")
    ap.add_argument("--envs", default="CartPole-v1,Breakout-MinAtar")
    ap.add_argument("--seeds", default="1,16")
    ap.add_argument("--rounds", type=int, default=1,
                    help="timed runs of each row, round-robin over the rows of one env and seed "
                         "count after all of them compiled; rows report the median")
    ap.add_argument("--targets", default="reference,n1,n3,adaptive,retrace",
                    help="comma list of reference, n1, n1-cond, n1-plain, n1-plain-cond, n1-noclip, n1-nodouble, n3, adaptive, retrace")
    args = ap.parse_args(argv)
    out = Path(args.out)
    steps_for = {"CartPole-v1": 500_000, "Breakout-MinAtar": 1_000_000}
    base = dict(num_envs=10, buffer_size=10_000, batch_size=128, updates_per_iter=1,
                target_update_every=500, lr=2.5e-4, learning_starts=10_000, network="mlp",
                eval_episodes=8, progress=False)
    # "n1-plain" is the reference's algorithm (max over the target network, no double DQN, no
    # gradient clipping); "n1" is our default (double DQN: one more forward pass of the online
    # network per update; global-norm clipping at 10). "n1-cond" is "n1" with learning gated by a
    # lax.cond, as before session 6 (the default, learn_gate auto, is a select on a GPU: no host
    # round trip per iteration; and a cond on a CPU, so there "n1-plain" = "n1-plain-cond").
    targets = {"n1": dict(target="nstep", n=1),
               "n1-cond": dict(target="nstep", n=1, learn_gate="cond"),
               "n1-plain": dict(target="nstep", n=1, double=False, max_grad_norm=0.0),
               "n1-plain-cond": dict(target="nstep", n=1, double=False, max_grad_norm=0.0,
                                     learn_gate="cond"),
               # What each of the two differences costs: n1 without clipping, n1 without double DQN.
               "n1-noclip": dict(target="nstep", n=1, max_grad_norm=0.0),
               "n1-nodouble": dict(target="nstep", n=1, double=False),
               "n3": dict(target="nstep", n=3),
               "adaptive": dict(target="adaptive", n_max=8), "retrace": dict(target="retrace", trace_length=8)}
    unknown = sorted(set(args.targets.split(",")) - set(targets) - {"reference"})
    if unknown:
        ap.error(f"unknown target(s) {unknown}; choose from reference, {', '.join(targets)}")
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for env in args.envs.split(","):
        steps = 40_000 if args.quick else steps_for.get(env, 1_000_000)
        for seeds in [int(s) for s in args.seeds.split(",")]:
            if args.quick:
                seeds = min(seeds, 4)
            prepared = {}
            for name in args.targets.split(","):
                if name in prepared:
                    continue
                if name == "reference":
                    ls = 2_000 if args.quick else base["learning_starts"]
                    prepared[name] = prepare_reference(env, steps, seeds, ls)
                    continue
                # One greedy evaluation, at the end (the reference evaluates nothing): up to
                # session 6 our rows ran five, sequential scans of 5% as many iterations as
                # training's (episodes of up to 500 CartPole / 1,000 Breakout steps; each
                # iteration a forward pass and an env step, no update).
                cfg = dqn.DQNConfig(env=env, steps=steps, eval_every=steps,
                                    **{**base, **targets[name]})
                if args.quick:
                    cfg = dataclasses.replace(cfg, learning_starts=2_000)
                prepared[name] = prepare_config(cfg, seeds)
            for row in time_rows(prepared, args.rounds):
                rows.append(row)
                print(json.dumps(row), flush=True)
    (out / "bench_dqn.json").write_text(json.dumps(dict(device=jax.devices()[0].device_kind,
                                                        backend=jax.default_backend(), rows=rows), indent=1))
    print(f"\ndevice: {jax.devices()[0].device_kind}")
    print("final eval: our rows' last greedy evaluation; the reference's mean training return over "
          "its last 10% of steps (epsilon-greedy)")
    print(f"run s: median of {args.rounds} round(s), round-robin over the rows of one env and seed count")
    print("| env | target | seeds | steps | run s | compile s | env steps/s per seed | updates/s | vs n=1 same seeds | vs reference same seeds | final eval |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    def ratio(r, label):
        base_row = next((x for x in rows if x["env"] == r["env"] and x["seeds"] == r["seeds"]
                         and x["label"] == label), None)
        return f"{r['run_s'] / base_row['run_s']:.2f}x" if base_row else "-"

    for r in rows:
        print(f"| {r['env']} | {r['label']} | {r['seeds']} | {r['env_steps']} | {r['run_s']} | {r['compile_s']} | "
              f"{r['sps_per_seed']:,.0f} | {r['updates_per_s']:,.0f} | {ratio(r, 'n1')} | "
              f"{ratio(r, 'reference')} | {r['final_eval_mean']:.1f} |")


if __name__ == "__main__":
    main()
