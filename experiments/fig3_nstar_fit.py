"""Paper Figure 3: n*(p) = argmin_n |E^p(G^n)| per policy-age bucket, and the exponential fit of
paper Eq. 7, n*(p) ~ n_max * exp(-ln(n_max) * min(1, p/d)), giving n_max and d.

Only the total error is needed here (the learned Q bootstraps, ground truth q_pi(s,a) by MC), so
this is far cheaper than Figure 1 and uses more samples.

    python experiments/fig3_nstar_fit.py --quick --out runs/fig3

Writes fig3_nstar_fit.png, fig3_nstar_fit.csv and fig3_summary.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/fig3")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None)
    args = p.parse_args(argv)
    from anstep_jax.analysis import fits, interfaces, pipeline

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    cfg = pipeline.tabular_config(args.quick, **({} if args.steps is None else dict(steps=args.steps)))
    base = pipeline.AnalysisSettings.quick() if args.quick else pipeline.AnalysisSettings()
    # n* needs only the total error: a one-point grid keeps the off-policy MC negligible.
    settings = dataclasses.replace(base, grid=(1,), batch_size=base.batch_size * 3,
                                   num_buckets=base.num_buckets + 2)
    state, metrics = pipeline.train_snapshot(cfg, args.seed)
    model = interfaces.tabular_model(cfg)
    terms, dec, h = pipeline.measure_decomposition(model, state.q, state.buffer, state.update_count,
                                                   settings)
    rows, fit = pipeline.nstar_table(dec, "tabular")
    pipeline.write_csv(out / "fig3_nstar_fit.csv", rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ages = np.array([r["age"] for r in rows])
    axes[0].plot(ages, [r["n_star"] for r in rows], "o", label="n*(p) measured")
    if np.isfinite(fit["d"]):
        grid = np.linspace(0, ages.max() * 1.05, 200)
        axes[0].plot(grid, fits.eq7(grid, fit["n_max"], fit["d"]), "-",
                     label=f"Eq. 7: n_max={fit['n_max']:.1f}, d={fit['d']:.0f}, R^2={fit['r2']:.2f}")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("policy age (updates)")
    axes[0].set_ylabel("n*")
    axes[0].legend(fontsize=7)
    total = dec["total_all"]["mean"]
    cmap = plt.get_cmap("viridis")
    for b in range(total.shape[0]):
        if np.all(np.isfinite(total[b])):
            axes[1].plot(np.arange(1, total.shape[1] + 1), total[b],
                         color=cmap(b / max(total.shape[0] - 1, 1)), label=f"age~{dec['total_all']['age'][b]:.0f}")
    axes[1].axhline(0, color="k", lw=0.6)
    axes[1].set_xlabel("n")
    axes[1].set_ylabel("E^p(G^n)")
    axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "fig3_nstar_fit.png", dpi=110)
    plt.close(fig)
    summary = dict(agent="tabular", quick=args.quick, steps=cfg.steps, gamma=cfg.gamma,
                   window=settings.window, samples=settings.batch_size, mc_rollouts=settings.k,
                   final_eval_return=float(metrics["eval_return"][-1]),
                   n_star={f"{r['age']:.0f}": r["n_star"] for r in rows}, fit=fit,
                   wall_s=time.time() - t0)
    (out / "fig3_summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
