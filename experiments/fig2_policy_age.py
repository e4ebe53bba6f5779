"""Paper Figure 2: policy age predicts off-policyness E_mu |log pi(a|s) - log mu(a|s)|.

Trains the tabular agent and/or SAC on Pendulum-v1 (``--agent tabular|sac|both``; SAC's
``log pi`` / ``log mu`` are tanh-Gaussian densities of the stored action in [-1, 1]), then for replayed samples compares the current target policy's
log-probability of the stored action with the stored behaviour log-probability ``log_mu``,
bucketed by policy age, with a linear fit and its R^2.

    python experiments/fig2_policy_age.py --quick --out runs/fig2

Writes fig2_policy_age.png, fig2_policy_age.csv and fig2_summary.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path


def main(argv=None):
    from anstep_jax.analysis import pipeline

    args = pipeline.figure_parser(__doc__, "runs/fig2").parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    settings = pipeline.AnalysisSettings.quick() if args.quick else pipeline.AnalysisSettings()
    agents = pipeline.figure_agents(args.agent)
    rows, summaries = [], {}
    for agent in agents:
        t1 = time.time()
        cfg = pipeline.agent_config(agent, args.quick,
                                    **pipeline.step_overrides(args))
        state, metrics = pipeline.train_snapshot(cfg, args.seed)
        model, params = pipeline.model_and_params(cfg, state)
        r, fit = pipeline.divergence_table(model, params, state.buffer, state.update_count,
                                           settings, agent)
        rows += r
        if fit["infinite_samples"]:
            print(f"{agent}: {fit['infinite_samples']} of {fit['samples']} samples have pi(a|s) = 0 for "
                  "their stored action (|log pi - log mu| infinite); the buckets and fits leave them out",
                  file=sys.stderr)
        summaries[agent] = dict(agent=agent, quick=args.quick, steps=cfg.steps,
                                updates=int(state.update_count),
                                final_eval_return=float(metrics["eval_return"][-1]), **fit,
                                wall_s=time.time() - t1)
    pipeline.write_csv(out / "fig2_policy_age.csv", rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(agents), figsize=(5 * len(agents), 3.6), squeeze=False)
    for ax, agent in zip(axes[0], agents, strict=True):
        rr = [r for r in rows if r["agent"] == agent]
        x = [r["age"] for r in rr]
        ax.errorbar(x, [r["abs_log_ratio"] for r in rr], yerr=[r["abs_log_ratio_se"] for r in rr],
                    fmt="o", ms=4, label=agent)
        bf = summaries[agent]["bucket_fit"]
        ax.plot(x, [r["fit"] for r in rr], "-", label=f"linear fit, R^2={bf['r2']:.2f}")
        ax.set_xlabel("policy age (updates)")
        ax.set_ylabel("E_mu |log pi(a|s) - log mu(a|s)|")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig2_policy_age.png", dpi=110)
    plt.close(fig)
    return pipeline.write_summary(out / "fig2_summary.json", summaries, t0)


if __name__ == "__main__":
    main()
