"""TPE search of the adaptive target's (n_max, d) on one task (paper Sec. 5.2).

Each batch of trials is one compiled, vmapped call (trials x seeds); the study is kept in an
optuna storage (--storage: .db -> SQLite, else a journal file), so rerunning resumes it and
several processes can work on the same study.

    python experiments/tpe_search.py --quick --out runs/tpe     # tabular Pendulum, ~1 min on CPU
    python experiments/tpe_search.py --out runs/tpe             # full (GPU)

Writes tpe_search.csv (one row per trial of this call), tpe_search.png (objective per trial and
the sampled (n_max, d)) and tpe_summary.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/tpe")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--agent", default="tabular", choices=("tabular", "dqn", "sac"))
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--trials-per-batch", type=int, default=None)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--final-weight", type=float, default=0.5,
                   help="objective = w * final return + (1 - w) * area under the curve")
    p.add_argument("--storage", default=None, help="optuna storage file (default OUT/study.log)")
    p.add_argument("--study-name", default="anstep-tpe")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from anstep_jax import tune

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    config_cls, _ = tune.make_agent(args.agent)
    if args.agent != "tabular":
        config = config_cls(seed=args.seed)
        space = tune.SearchSpace()
    elif args.quick:
        config = config_cls(steps=8_000, eval_every=2_000, buffer_size=8_000, learning_starts=500,
                            eval_episodes=4, seed=args.seed)
        space = tune.SearchSpace(n_max_low=1, n_max_high=16, d_low=0.02, d_high=2.0)
    else:
        config = config_cls(steps=200_000, eval_every=10_000, buffer_size=40_000, seed=args.seed)
        space = tune.SearchSpace(n_max_low=1, n_max_high=64, d_low=0.01, d_high=4.0)
    trials = args.trials or (8 if args.quick else 64)
    per_batch = args.trials_per_batch or (4 if args.quick else 8)
    seeds = args.seeds or (2 if args.quick else 8)
    result = tune.run_search(config, agent=args.agent, n_trials=trials, trials_per_batch=per_batch,
                             seeds=seeds, space=space, final_weight=args.final_weight,
                             storage=args.storage or str(out / "study.log"),
                             study_name=args.study_name, sampler_seed=args.seed)
    from anstep_jax.analysis.pipeline import write_csv

    write_csv(out / "tpe_search.csv", result["trials"])
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["trials"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot([r["trial"] for r in rows], [r["objective"] for r in rows], "o-")
    axes[0].set_xlabel("trial")
    axes[0].set_ylabel(f"objective (w={args.final_weight})")
    sc = axes[1].scatter([r["n_max"] for r in rows], [r["d"] for r in rows],
                         c=[r["objective"] for r in rows], cmap="viridis")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("n_max")
    axes[1].set_ylabel(f"d ({config.decay_unit})")
    fig.colorbar(sc, ax=axes[1], label="objective")
    fig.tight_layout()
    fig.savefig(out / "tpe_search.png", dpi=110)
    plt.close(fig)
    summary = dict(agent=args.agent, quick=args.quick, trials_this_call=len(rows),
                   total_trials=result["total_trials"], best_params=result["best_params"],
                   best_value=result["best_value"], final_weight=args.final_weight,
                   decay_unit=config.decay_unit, storage=result["storage"], wall_s=time.time() - t0)
    (out / "tpe_summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
