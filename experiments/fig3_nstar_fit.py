"""Paper Figure 3: n*(p) = argmin_n |E^p(G^n)| per policy-age bucket, and the exponential fit of
paper Eq. 7, n*(p) ~ n_max * exp(-ln(n_max) * min(1, p/d)), giving n_max and d.

Only the total error is needed here (the learned Q bootstraps, ground truth q_pi(s,a) by MC), so
this is far cheaper than Figure 1 and uses more samples.  ``--agent tabular|sac|both`` (SAC on
Pendulum-v1, soft returns, see ``anstep_jax.agents.sac.analysis_model``).

    python experiments/fig3_nstar_fit.py --quick --out runs/fig3

Writes fig3_nstar_fit.png, fig3_nstar_fit.csv and fig3_summary.json.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    from anstep_jax.analysis import fits, pipeline

    args = pipeline.figure_parser(__doc__, "runs/fig3").parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    base = pipeline.AnalysisSettings.quick() if args.quick else pipeline.AnalysisSettings()
    # n* needs only the total error: a one-point grid keeps the off-policy MC negligible.
    settings = dataclasses.replace(base, grid=(1,), batch_size=base.batch_size * 3,
                                   num_buckets=base.num_buckets + 2)
    agents = pipeline.figure_agents(args.agent)
    rows, decs, summaries = [], {}, {}
    for agent in agents:
        t1 = time.time()
        cfg = pipeline.agent_config(agent, args.quick,
                                    **pipeline.step_overrides(args))
        state, metrics = pipeline.train_snapshot(cfg, args.seed)
        model, params = pipeline.model_and_params(cfg, state)
        terms, decs[agent], h = pipeline.measure_decomposition(
            model, params, state.buffer, state.update_count, settings)
        r, fit = pipeline.nstar_table(decs[agent], agent, window=settings.window)
        rows += r
        summaries[agent] = dict(
            agent=agent, quick=args.quick, steps=cfg.steps, updates=int(state.update_count),
            gamma=cfg.gamma, window=settings.window, samples=settings.batch_size,
            mc_rollouts=settings.k, final_eval_return=float(metrics["eval_return"][-1]),
            n_star={f"{x['age']:.0f}": x["n_star"] for x in r}, fit=fit, wall_s=time.time() - t1)
    pipeline.write_csv(out / "fig3_nstar_fit.csv", rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(agents), 2, figsize=(10, 3.6 * len(agents)), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for row_axes, agent in zip(axes, agents, strict=True):
        rr = [x for x in rows if x["agent"] == agent]
        fit, dec = summaries[agent]["fit"], decs[agent]
        ages = np.array([x["age"] for x in rr])
        row_axes[0].plot(ages, [x["n_star"] for x in rr], "o", label=f"{agent}: n*(p) measured")
        if np.isfinite(fit["d"]) and len(ages):
            grid = np.linspace(0, ages.max() * 1.05, 200)
            row_axes[0].plot(grid, fits.eq7(grid, fit["n_max"], fit["d"]), "-",
                             label=f"Eq. 7: n_max={fit['n_max']:.1f}, d={fit['d']:.0f}, "
                                   f"R^2={fit['r2']:.2f}")
        row_axes[0].set_yscale("log")
        row_axes[0].set_xlabel("policy age (updates)")
        row_axes[0].set_ylabel("n*")
        row_axes[0].legend(fontsize=7)
        total = dec["total_all"]["mean"]
        for b in range(total.shape[0]):
            if np.all(np.isfinite(total[b])):
                row_axes[1].plot(np.arange(1, total.shape[1] + 1), total[b],
                                 color=cmap(b / max(total.shape[0] - 1, 1)),
                                 label=f"age~{dec['total_all']['age'][b]:.0f}")
        row_axes[1].axhline(0, color="k", lw=0.6)
        row_axes[1].set_xlabel("n")
        row_axes[1].set_ylabel(f"{agent}: E^p(G^n)")
        row_axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "fig3_nstar_fit.png", dpi=110)
    plt.close(fig)
    return pipeline.write_summary(out / "fig3_summary.json", summaries, t0)


if __name__ == "__main__":
    main()
