"""Paper Figure 1: the n-step target error split into off-policy bias and approximation error.

Trains the tabular Q-learning agent (discretised Pendulum-v1, replay with policy-age stamps),
snapshots it, and measures for each policy-age bucket and each n of a grid (paper Sec. 4.1):
total error E(G^n), off-policy bias E(G^n_{pi,q_pi;tau}), approximation error
E(G^n_{pi,Q_pi;tau~}) and the residual, against Monte-Carlo ground truth q_pi.

    python experiments/fig1_error_decomposition.py --quick --out runs/fig1   # ~1 min on a CPU
    python experiments/fig1_error_decomposition.py --out runs/fig1           # full (GPU)

Writes fig1_error_decomposition.png, fig1_error_decomposition.csv and fig1_summary.json.
SAC rows (bottom row of the paper's figure) are not produced: see docs/analysis.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/fig1")
    p.add_argument("--quick", action="store_true", help="CPU-sized settings (about a minute)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="override training steps")
    return p.parse_args(argv)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("total", "offpolicy", "approx", "residual")
    ns = sorted({r["n"] for r in rows})
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, name in zip(axes, names, strict=True):
        for i, n in enumerate(ns):
            rr = [r for r in rows if r["n"] == n]
            x = [r["age"] for r in rr]
            y = np.array([r[name] for r in rr])
            se = np.array([r[name + "_se"] for r in rr])
            c = cmap(i / max(len(ns) - 1, 1))
            ax.plot(x, y, "-o", ms=3, color=c, label=f"n={n}")
            ax.fill_between(x, y - se, y + se, color=c, alpha=0.15)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(name)
        ax.set_xlabel("policy age (updates)")
    axes[0].set_ylabel("error vs MC q_pi")
    axes[-1].legend(fontsize=7, ncol=2)
    fig.suptitle("tabular Q-learning, Pendulum-v1: E(G^n) = offpolicy + approx + residual")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    args = parse(argv)
    from anstep_jax.analysis import interfaces, pipeline

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    over = {} if args.steps is None else dict(steps=args.steps)
    cfg = pipeline.tabular_config(args.quick, **over)
    settings = pipeline.AnalysisSettings.quick() if args.quick else pipeline.AnalysisSettings()
    state, metrics = pipeline.train_snapshot(cfg, args.seed)
    model = interfaces.tabular_model(cfg)
    terms, dec, h = pipeline.measure_decomposition(model, state.q, state.buffer, state.update_count,
                                                   settings)
    rows = pipeline.decomposition_rows(dec, settings.grid, "tabular")
    pipeline.write_csv(out / "fig1_error_decomposition.csv", rows)
    plot(rows, out / "fig1_error_decomposition.png")
    mag = {name: float(np.nanmean(np.abs([r[name] for r in rows])))
           for name in ("total", "offpolicy", "approx", "residual")}
    summary = dict(
        agent="tabular", quick=args.quick, steps=cfg.steps, gamma=cfg.gamma, mc_horizon=h,
        mc_rollouts=settings.k, samples=settings.batch_size,
        final_eval_return=float(metrics["eval_return"][-1]),
        mean_q_mc_se=float(np.mean(terms["q_se"])), mean_v_mc_se=float(np.mean(terms["v_se"])),
        mean_abs=mag,
        mean_by_n={name: {int(n): float(np.nanmean([r[name] for r in rows if r["n"] == n]))
                          for n in settings.grid} for name in ("total", "offpolicy", "approx", "residual")},
        sac="not done (the SAC buffer stores no simulator state; see docs/analysis.md)",
        wall_s=time.time() - t0,
    )
    (out / "fig1_summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
