"""End-to-end helpers behind the figure scripts: train, snapshot, measure, tabulate, write CSV.

A measurement is taken on one snapshot of a trained agent: its replay buffer is the data ``mu``
generated (paper Eq. 2's ``E_mu``), its current table/networks are pi and Q, and its update
counter gives each replayed sample its policy age.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from anstep_jax.analysis import decomposition as dec_lib
from anstep_jax.analysis import fits, interfaces
from anstep_jax.analysis.groundtruth import horizon


@dataclass(frozen=True)
class AnalysisSettings:
    """How much Monte Carlo to spend.  ``quick()`` runs in well under a minute on a 2-core CPU."""

    batch_size: int = 2048  # replayed samples (s, a) measured
    window: int = 128  # N: n = 1..N for the total error and n* (paper Fig. 3 stops at 128)
    grid: tuple[int, ...] = field(default_factory=lambda: dec_lib.default_grid(128))
    k: int = 32  # MC rollouts per ground-truth estimate
    tol: float = 1e-3  # rollout horizon H: first H with gamma^H < tol
    num_buckets: int = 10  # policy-age buckets
    divergence_batch: int = 16384  # samples for paper Fig. 2
    seed: int = 0
    sample_chunk: int = 128  # samples whose MC rollouts run at once (memory; results unchanged)

    @staticmethod
    def quick() -> AnalysisSettings:
        return AnalysisSettings(batch_size=384, window=64, grid=(1, 2, 4, 8, 16, 32, 64), k=6,
                                num_buckets=6, divergence_batch=8192)


def tabular_config(quick: bool, **overrides):
    """The tabular agent's settings for the figures: ``quick`` (CPU, ~20 s) or full (GPU)."""
    from anstep_jax.agents.tabular import TabularConfig

    base = (dict(steps=40_000, eval_every=20_000, buffer_size=20_000, gamma=0.98, n_max=16)
            if quick else
            dict(steps=1_000_000, eval_every=50_000, buffer_size=200_000, gamma=0.99, n_max=32))
    base.update(overrides)
    return TabularConfig(**base)


def sac_config(quick: bool, **overrides):
    """SAC on gymnax Pendulum-v1 for the figures (env states stored in replay): ``quick`` (CPU,
    ~40 s: 16k steps, 2 x 64 hidden units, 7.5k updates) or full (GPU).  Same gamma, adaptive
    target (n_max 16, d = 0.5 buffer span), 4 envs and all-data-kept buffer as the tabular quick
    setting."""
    from anstep_jax.agents.sac import SACConfig

    base = dict(env="Pendulum-v1", store_env_state=True, num_envs=4, batch_size=256, lr=1e-3,
                learning_starts=1000, target="adaptive", n_max=16, decay=0.5,
                decay_unit="buffer", eval_episodes=8)
    base.update(dict(steps=16_000, eval_every=8_000, buffer_size=16_000, gamma=0.98, hidden=64,
                     updates_per_iter=2)
                if quick else
                dict(steps=200_000, eval_every=20_000, buffer_size=200_000, gamma=0.99, hidden=256,
                     updates_per_iter=4))
    base.update(overrides)
    return SACConfig(**base)


def agent_config(agent: str, quick: bool, **overrides):
    """:func:`tabular_config` or :func:`sac_config`."""
    if agent == "tabular":
        return tabular_config(quick, **overrides)
    if agent == "sac":
        return sac_config(quick, **overrides)
    raise ValueError(f"unknown agent {agent!r} (tabular | sac)")


def train_snapshot(config, seed: int = 0):
    """Train one seed of the tabular agent (a ``TabularConfig``) or SAC (a ``SACConfig``);
    returns ``(final_state, metrics as numpy)``."""
    from anstep_jax.agents import sac, tabular

    mod = sac if isinstance(config, sac.SACConfig) else tabular
    trainer = mod.make_trainer(config)
    state, metrics = jax.jit(trainer.train)(jax.random.PRNGKey(seed))
    return state, jax.tree.map(np.asarray, metrics)


def model_and_params(config, state, **model_kwargs):
    """``(AnalysisModel, params)`` of a trained state: the table for the tabular agent;
    :func:`anstep_jax.agents.sac.analysis_params` (target critics) for SAC."""
    from anstep_jax.agents import sac

    if isinstance(config, sac.SACConfig):
        if "env_state" not in state.buffer.data:
            raise ValueError("the SAC buffer has no env states: train with store_env_state=True")
        critic = model_kwargs.pop("critic", "target")
        return interfaces.sac_model(config, **model_kwargs), interfaces.sac_params(state, critic)
    return interfaces.tabular_model(config), interfaces.tabular_params(state)


def measure_decomposition(model, params, buf, update_count, settings: AnalysisSettings,
                          state_field="env_state", next_state_field="next_env_state"):
    """Per-sample terms (numpy) and their bucketed decomposition."""
    h = max(horizon(model.gamma, settings.tol), settings.window)
    terms = dec_lib.error_terms(
        model, params, buf, update_count, jax.random.PRNGKey(settings.seed),
        batch_size=settings.batch_size, window=settings.window, grid=tuple(settings.grid), h=h,
        k=settings.k, state_field=state_field, next_state_field=next_state_field,
        sample_chunk=settings.sample_chunk)
    terms = jax.tree.map(np.asarray, terms)
    edges = dec_lib.age_edges(terms["age"], settings.num_buckets)
    return terms, dec_lib.decompose(terms, edges), h


def decomposition_rows(dec, grid, agent: str) -> list[dict]:
    """One CSV row per (age bucket, n) with the four quantities and their standard errors."""
    rows = []
    nb = len(dec["total"]["count"])
    for b in range(nb):
        for j, n in enumerate(grid):
            row = dict(agent=agent, bucket=b, age=dec["total"]["age"][b],
                       count=int(dec["total"]["count"][b]), n=int(n))
            for name in dec_lib.TERMS:
                row[name] = dec[name]["mean"][b, j]
                row[name + "_se"] = dec[name]["se"][b, j]
            rows.append(row)
    return rows


def nstar_table(dec, agent: str, window: int | None = None) -> tuple[list[dict], dict]:
    """n*(p) per bucket (paper Eq. 5) and the Eq. 7 fit; rows and the fit dict. ``window`` (N,
    the largest n measured) bounds the fit's n_max: n* cannot exceed it, and without the bound a
    step from n* = N to 1 fits with an n_max that grows without limit (``fits.fit_adaptive_n``)."""
    total = dec["total_all"]
    nstar = dec_lib.n_star(total["mean"])
    ages = total["age"]
    fit = fits.fit_adaptive_n(ages, nstar, n_max_bound=window)
    rows = []
    for b in range(len(nstar)):
        if not np.isfinite(nstar[b]):
            continue
        j = int(nstar[b]) - 1
        rows.append(dict(
            agent=agent, bucket=b, age=ages[b], count=int(total["count"][b]), n_star=int(nstar[b]),
            error_at_n_star=total["mean"][b, j], error_at_n_star_se=total["se"][b, j],
            error_n1=total["mean"][b, 0], error_n_max=total["mean"][b, -1],
            fit_n=float(fits.eq7(ages[b], fit["n_max"], fit["d"])) if math.isfinite(fit["n_max"]) else math.nan,
        ))
    return rows, fit


def divergence_table(model, params, buf, update_count, settings: AnalysisSettings, agent: str):
    """Paper Fig. 2: bucketed ``E_mu |log pi - log mu|`` against policy age with a linear fit."""
    out = jax.tree.map(np.asarray, dec_lib.policy_divergence(
        model, params, buf, update_count, jax.random.PRNGKey(settings.seed + 1),
        batch_size=settings.divergence_batch))
    edges = dec_lib.age_edges(out["age"], max(settings.num_buckets, 10))
    # pi(a|s) = 0 for a stored action (a greedy target, target_epsilon 0) makes |log pi - log mu|
    # infinite: off-policy without bound, which no mean or fit can hold. The buckets and fits use
    # the finite samples; each row counts the others of its bucket, the summary all of them (a
    # bucket with no finite sample has no row).
    finite = np.isfinite(out["abs_log_ratio"])
    stats = dec_lib.bucket_stats(out["age"][finite], out["abs_log_ratio"][finite], edges)
    all_counts = dec_lib.bucket_stats(out["age"], np.zeros_like(out["abs_log_ratio"]), edges)["count"]
    ok = stats["count"] > 0
    fit_b = fits.linear_fit(stats["age"][ok], stats["mean"][ok])
    fit_s = fits.linear_fit(out["age"][finite], out["abs_log_ratio"][finite])
    rows = [dict(agent=agent, bucket=b, age=stats["age"][b], count=int(stats["count"][b]),
                 infinite=int(all_counts[b] - stats["count"][b]),
                 abs_log_ratio=stats["mean"][b], abs_log_ratio_se=stats["se"][b],
                 fit=fit_b["slope"] * stats["age"][b] + fit_b["intercept"])
            for b in range(len(stats["count"])) if stats["count"][b] > 0]
    return rows, dict(bucket_fit=fit_b, sample_fit=fit_s, infinite_samples=int(np.sum(~finite)),
                      samples=int(out["abs_log_ratio"].size))


def figure_parser(doc: str, out_default: str):
    """The options every figure command shares: ``--out --quick --seed --steps --agent``.  Its
    ``parse_args`` also builds and validates each agent's config, so bad input (``--steps 0``)
    is one line and exit 2 before anything is trained or written, and refuses an ``--out`` that
    holds this figure's earlier results unless ``--overwrite``."""
    import argparse

    from anstep_jax.config import ConfigError

    class FigureParser(argparse.ArgumentParser):
        def parse_args(self, args=None, namespace=None):
            parsed = super().parse_args(args, namespace)
            try:
                for agent in figure_agents(parsed.agent):
                    agent_config(agent, parsed.quick, **step_overrides(parsed)).validate()
            except ConfigError as e:
                self.error(str(e))
            if (Path(parsed.out) / summary).exists() and not parsed.overwrite:
                self.error(f"--out {parsed.out} already holds these results ({summary}); "
                           "pass --overwrite to replace them")
            return parsed

    summary = f"{Path(out_default).name}_summary.json"  # runs/fig1 -> fig1_summary.json
    p = FigureParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--overwrite", action="store_true",
                   help=f"replace the results of an earlier run in --out (its {summary} and the rest)")
    p.add_argument("--out", default=out_default)
    p.add_argument("--quick", action="store_true", help="CPU-sized settings (about a minute)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="override training steps")
    p.add_argument("--agent", default="tabular", choices=("tabular", "sac", "both"))
    return p


def figure_agents(agent: str) -> tuple[str, ...]:
    """``--agent`` as the tuple of agents to run (``both`` = tabular then SAC)."""
    return ("tabular", "sac") if agent == "both" else (agent,)


def step_overrides(args) -> dict:
    """Config overrides from ``--steps`` (none when it is not given)."""
    return {} if args.steps is None else dict(steps=args.steps)


def write_summary(path, summaries: dict, t0: float) -> dict:
    """One agent's summary as is, several under ``agents`` with the total wall time; written to
    ``path`` as JSON, printed, and returned."""
    import json
    import time

    agents = list(summaries)
    summary = (summaries[agents[0]] if len(agents) == 1
               else dict(agents=summaries, wall_s=time.time() - t0))
    Path(path).write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


def write_csv(path, rows: list[dict]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not rows:
        raise ValueError(f"no rows to write to {path}")
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (float(v) if isinstance(v, (np.floating, np.integer)) else v)
                        for k, v in r.items()})
    return path


def read_csv(path) -> list[dict]:
    with Path(path).open() as f:
        return list(csv.DictReader(f))
