"""TPE search of the adaptive target's (n_max, d) on one task (paper Sec. 5.2).

Each batch of trials is one compiled, vmapped call (trials x seeds); the study is kept in an
optuna storage (--storage: .db -> SQLite, else a journal file), so rerunning resumes it and
several processes can work on the same study.

    python experiments/tpe_search.py --quick --out runs/tpe     # tabular Pendulum, ~1 min on CPU
    python experiments/tpe_search.py --out runs/tpe             # full (GPU)
    python experiments/tpe_search.py --config experiments/configs/acrobot.yaml --out runs/tpe_acrobot \
        --trials 16 --compare-fixed 1,3,8                         # an experiment file's task

``--config FILE`` tunes on an experiment file's task: its ``agent`` and ``config`` (variants are
ignored: the search makes its own); ``--set KEY=VALUE`` changes a field of it, as in sweep.py.

Writes tpe_search.csv (one row per trial; a resumed study appends), tpe_search.png (objective per
trial and the sampled (n_max, d) of the whole study, and the held-out comparison),
tpe_compare.csv (the study's best (n_max, d) against fixed n on fresh seeds, ``--compare-fixed``)
and tpe_summary.json.  ``--trials 0`` only reruns the comparison on an existing study.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path


def _range(text: str, what: str, kind: type) -> tuple:
    """``LOW,HIGH`` of ``kind`` (int for n_max, >= 1; float for d, > 0), LOW <= HIGH."""
    from anstep_jax.config import ConfigError

    try:
        low, high = (kind(x) for x in text.split(","))
    except ValueError:
        raise ConfigError(f"{what} takes LOW,HIGH {'integers' if kind is int else 'numbers'}, got {text!r}") from None
    if not ((1 <= low if kind is int else 0 < low) and low <= high < float("inf")):
        raise ConfigError(f"{what} needs {'1 <=' if kind is int else '0 <'} LOW <= HIGH, got {text!r}")
    return low, high


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/tpe")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--agent", default=None, choices=("tabular", "dqn", "sac"),
                   help="default tabular, or the agent of --config")
    p.add_argument("--config", default=None, help="an experiment file (experiments/configs/*.yaml) whose "
                   "agent and config fields set the task; its variants are ignored")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change a config field (repeatable)")
    p.add_argument("--n-max-range", default=None, metavar="LOW,HIGH",
                   help="integer range of n_max searched (default 1,32; tabular full 1,64, quick 1,16)")
    p.add_argument("--d-range", default=None, metavar="LOW,HIGH",
                   help="range of d searched, log-uniform, in the config's decay_unit")
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--trials-per-batch", type=int, default=None)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--final-weight", type=float, default=0.5,
                   help="objective = w * final return + (1 - w) * area under the curve")
    p.add_argument("--storage", default=None, help="optuna storage file (default OUT/study.log)")
    p.add_argument("--study-name", default="anstep-tpe")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--compare-fixed", default=None,
                   help="comma list of fixed n to compare the study's best (n_max, d) with on fresh "
                        "seeds after the trials (default 1,4 quick, 1,4,16,32 full; 'none' skips)")
    args = p.parse_args(argv)
    if args.trials is not None and args.trials < 0:
        p.error(f"--trials must be >= 0, got {args.trials}")
    compare = args.compare_fixed or ("1,4" if args.quick else "1,4,16,32")
    try:
        fixed_ns = [] if compare == "none" else [int(x) for x in compare.split(",") if x]
    except ValueError:
        p.error(f"--compare-fixed takes a comma list of integers or 'none', got {compare!r}")
    from anstep_jax import tune
    from anstep_jax.config import ConfigError, from_dict, load_file, parse_sets

    out = Path(args.out)
    t0 = time.time()
    try:
        spec = load_file(args.config, "--config") if args.config else {}
        if args.config and args.quick:
            raise ConfigError("--quick and --config: choose one (--set steps=... makes a file's task smaller)")
        if args.set and not args.config:
            raise ConfigError("--set changes fields of --config; give an experiment file")
        agent = args.agent or spec.get("agent") or "tabular"
        if args.config and spec.get("agent") != agent:
            raise ConfigError(f"--agent {agent} but {args.config} is for agent {spec.get('agent')!r}")
        if not isinstance(spec.get("config", {}), dict):
            raise ConfigError(f"{args.config}: 'config' must be a mapping of field names to values")
        fields = {**spec.get("config", {}), **parse_sets(args.set), "seed": args.seed}
        config_cls, _ = tune.make_agent(agent)
        config = from_dict(config_cls, fields) if args.config else None
        n_range = _range(args.n_max_range, "--n-max-range", int) if args.n_max_range else None
        d_range = _range(args.d_range, "--d-range", float) if args.d_range else None
    except ConfigError as e:
        p.error(str(e))
    args.agent = agent
    if config is not None or agent != "tabular":  # a file's task, or an agent's defaults
        config = config if config is not None else config_cls(seed=args.seed)
        space = tune.SearchSpace()
        if args.config and args.seeds is None:
            args.seeds = config.seeds
    elif args.quick:
        config = config_cls(steps=8_000, eval_every=2_000, buffer_size=8_000, learning_starts=500,
                            eval_episodes=4, seed=args.seed)
        space = tune.SearchSpace(n_max_low=1, n_max_high=16, d_low=0.02, d_high=2.0)
    else:
        config = config_cls(steps=200_000, eval_every=10_000, buffer_size=40_000, seed=args.seed)
        space = tune.SearchSpace(n_max_low=1, n_max_high=64, d_low=0.01, d_high=4.0)
    if n_range:
        space = dataclasses.replace(space, n_max_low=n_range[0], n_max_high=n_range[1])
    if d_range:
        space = dataclasses.replace(space, d_low=d_range[0], d_high=d_range[1])
    else:  # the default ranges are buffer spans, whatever unit the config counts d in
        config, note = tune.searched_in_buffer_spans(config)
        if note:
            print(note, file=sys.stderr)
    if any(not 1 <= n <= space.n_max_high for n in fixed_ns):  # the program's window is n_max_high
        p.error(f"--compare-fixed values must lie in [1, {space.n_max_high}] (the largest n_max searched)")
    try:  # the task as the trials run it, checked before anything is compiled or written
        dataclasses.replace(config, target="adaptive", n_max=space.n_max_high, decay=space.d_high).validate()
    except ConfigError as e:
        p.error(str(e))
    trials = args.trials if args.trials is not None else (8 if args.quick else 64)
    per_batch = args.trials_per_batch or (4 if args.quick else 8)
    seeds = args.seeds or (2 if args.quick else 8)
    out.mkdir(parents=True, exist_ok=True)
    result = tune.run_search(config, agent=args.agent, n_trials=trials, trials_per_batch=per_batch,
                             seeds=seeds, space=space, final_weight=args.final_weight,
                             storage=args.storage or str(out / "study.log"),
                             study_name=args.study_name, sampler_seed=args.seed)
    held_out = []
    if fixed_ns and result["best_params"]:
        best = result["best_params"]
        held_out = tune.compare_with_fixed(config, agent=args.agent, space=space, seeds=seeds,
                                           n_max=best["n_max"], d=best["d"], fixed_ns=fixed_ns,
                                           final_weight=args.final_weight)
        for r in held_out:
            print(f"held out: {r['variant']}: objective {r['objective']:.2f} +- {r['objective_se']:.2f}"
                  f" (final {r['final_return']:.1f}, auc {r['auc']:.1f})")
    from anstep_jax.analysis.pipeline import write_csv

    if result["trials"]:  # appended: a resumed study keeps the rows of earlier calls
        earlier = []
        if (out / "tpe_search.csv").exists():
            with open(out / "tpe_search.csv", newline="") as f:
                earlier = [r for r in csv.DictReader(f) if int(r["trial"]) not in
                           {t["trial"] for t in result["trials"]}]
        write_csv(out / "tpe_search.csv", earlier + result["trials"])
    if held_out:
        write_csv(out / "tpe_compare.csv", held_out)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["study_trials"]  # every completed trial of the study, earlier calls' too
    fig, axes = plt.subplots(1, 3 if held_out else 2, figsize=(15 if held_out else 10, 3.6))
    axes[0].plot([r["trial"] for r in rows], [r["objective"] for r in rows], "o-")
    axes[0].set_xlabel("trial")
    axes[0].set_ylabel(f"objective (w={args.final_weight})")
    sc = axes[1].scatter([r["n_max"] for r in rows], [r["d"] for r in rows],
                         c=[r["objective"] for r in rows], cmap="viridis")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("n_max")
    axes[1].set_ylabel(f"d ({config.decay_unit})")
    fig.colorbar(sc, ax=axes[1], label="objective")
    if held_out:
        axes[2].bar(range(len(held_out)), [r["objective"] for r in held_out],
                    yerr=[r["objective_se"] for r in held_out], color=["C1"] + ["C0"] * (len(held_out) - 1))
        axes[2].set_xticks(range(len(held_out)), [r["variant"].replace(" d=", "\nd=") for r in held_out],
                           fontsize=7)
        axes[2].set_ylabel("objective, fresh seeds (+- SE)")
    fig.tight_layout()
    fig.savefig(out / "tpe_search.png", dpi=110)
    plt.close(fig)
    summary = dict(agent=args.agent, quick=args.quick, config_file=args.config, sets=args.set,
                   env=getattr(config, "env", None), steps=config.steps,
                   space=dataclasses.asdict(space), trials_this_call=len(rows),
                   total_trials=result["total_trials"], best_params=result["best_params"],
                   best_value=result["best_value"], final_weight=args.final_weight,
                   decay_unit=config.decay_unit, storage=result["storage"], held_out=held_out,
                   wall_s=time.time() - t0)
    calls = []  # one entry per call on this study, earlier calls kept
    if (out / "tpe_summary.json").exists():
        try:
            prev = json.loads((out / "tpe_summary.json").read_text())
            calls = prev.get("calls") or [{k: prev.get(k) for k in ("trials_this_call", "wall_s")}]
        except (ValueError, AttributeError):
            calls = []
    summary["calls"] = calls + [dict(trials_this_call=len(result["trials"]),
                                     held_out=len(held_out), wall_s=summary["wall_s"],
                                     date=time.strftime("%Y-%m-%d %H:%M"))]
    (out / "tpe_summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
