"""TPE search of the adaptive target's ``(n_max, d)`` (paper Sec. 5.2; Bergstra et al. 2011).

The paper tunes ``(n_max, d)`` with the tree-structured Parzen estimator on one task and reuses
them everywhere.  Here each *trial* trains a vmapped batch of seeds, and because ``n_max`` and
``d`` are data (:class:`~anstep_jax.agents.common.TargetParams`), every trial of a study runs the
*same compiled program*: the trainer is built once with ``window = n_max_high`` (the upper bound
of the search space) and ``trials_per_batch`` trials are asked from the sampler at a time and
trained together in one call (``vmap`` over trials x seeds).

Objective (maximised): ``w * final_return + (1 - w) * auc``, where ``final_return`` is the mean
evaluation return at the last evaluation, ``auc`` the mean evaluation return over all
evaluations (the normalised area under the learning curve), both averaged over seeds, and ``w``
is ``final_weight``.

The study lives in an optuna storage so it can be resumed and shared by several processes
(``load_if_exists=True``): a path ending in ``.db``/``.sqlite`` is an SQLite RDB storage, any other
path a ``JournalStorage`` on a file (safe for several processes on one machine).  optuna is
imported lazily (the ``tune`` extra).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from anstep_jax.agents.common import TargetParams
from anstep_jax.plotting import area_under_curve


@dataclass(frozen=True)
class SearchSpace:
    """``n_max`` integer in ``[n_max_low, n_max_high]``, ``d`` log-uniform in ``[d_low, d_high]``
    (in the config's ``decay_unit``; the default ranges are in buffer spans: see
    :func:`searched_in_buffer_spans`)."""

    n_max_low: int = 1
    n_max_high: int = 32
    d_low: float = 0.01
    d_high: float = 2.0


def searched_in_buffer_spans(config):
    """``(config, note)``: the default ranges of d are fractions of the buffer's age span
    (``decay_unit="buffer"``); a config counting d in learner updates (SAC's default) would search
    d in [0.01, 2] *updates*, n = 1 for all but the freshest data. Such a config is switched to
    buffer spans, with a note saying so; ``note`` is None where nothing changed."""
    if config.decay_unit == "buffer":
        return config, None
    return replace(config, decay_unit="buffer"), (
        f"note: d is searched in buffer spans (the default range; the config counts d in "
        f"{config.decay_unit}): give --d-range LOW,HIGH to search in {config.decay_unit}")


def objective_value(eval_returns, final_weight: float) -> float:
    """``w * final + (1 - w) * auc`` from ``eval_returns`` [seeds, evaluations]."""
    r = np.asarray(eval_returns, np.float64)
    if r.ndim == 1:
        r = r[None]
    final = float(np.mean(r[:, -1]))
    auc = area_under_curve(r)
    return final_weight * final + (1.0 - final_weight) * auc


def make_agent(agent: str):
    """``(ConfigClass, make_trainer)`` of an agent name."""
    if agent == "tabular":
        from anstep_jax.agents import tabular as mod

        return mod.TabularConfig, mod.make_trainer
    if agent == "dqn":
        from anstep_jax.agents import dqn as mod

        return mod.DQNConfig, mod.make_trainer
    if agent == "sac":
        from anstep_jax.agents import sac as mod

        return mod.SACConfig, mod.make_trainer
    raise ValueError(f"unknown agent {agent!r}; choose tabular, dqn or sac")


def make_batch_runner(config, make_trainer, space: SearchSpace, seeds: int):
    """One compiled program for every trial: ``run(variants[T], base_key) -> eval_returns
    [T, seeds, evals]``.  ``variants`` are stacked :class:`TargetParams` (n_max, decay in updates)."""
    config = replace(config, target="adaptive", n_max=space.n_max_high)
    trainer = make_trainer(config, window=space.n_max_high)

    def one(key, variant):
        _, metrics = trainer.train(key, variant)
        return metrics["eval_return"]

    per_trial = jax.vmap(one, in_axes=(0, None))  # seeds
    batched = jax.jit(jax.vmap(per_trial, in_axes=(None, 0)))  # trials

    def run(variants: TargetParams, base_seed: int):
        keys = jax.random.split(jax.random.PRNGKey(base_seed), seeds)
        return np.asarray(batched(keys, variants))

    return trainer, run


def decay_to_updates(config, decay: float) -> float:
    """A searched ``d`` (in ``config.decay_unit``) in learner updates (see agents.common)."""
    from anstep_jax.agents.common import decay_in_updates

    return decay_in_updates(replace(config, decay=decay), config.buffer_size,
                            getattr(config, "updates_per_iter", 1))


def open_study(storage: str, study_name: str, seed: int = 0):
    """Create or load (``load_if_exists=True``) a maximising TPE study in ``storage``."""
    import optuna

    path = Path(storage)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix in (".db", ".sqlite", ".sqlite3"):
        store: Any = f"sqlite:///{path}"
    else:
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        store = JournalStorage(JournalFileBackend(str(path)))
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=5)
    return optuna.create_study(study_name=study_name, storage=store, sampler=sampler,
                               direction="maximize", load_if_exists=True)


def run_search(config, *, agent: str = "tabular", n_trials: int = 20, trials_per_batch: int = 4,
               seeds: int = 2, space: SearchSpace = SearchSpace(), final_weight: float = 0.5,
               storage: str = "runs/tpe/study.log", study_name: str = "anstep-tpe",
               sampler_seed: int = 0, log=print) -> dict:
    """Run ``n_trials`` more TPE trials (ask/tell, ``trials_per_batch`` per compiled call).

    Returns a dict with the best parameters and value and one row per trial of this call.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    _, make_trainer = make_agent(agent)
    study = open_study(storage, study_name, sampler_seed)
    _, run = make_batch_runner(config, make_trainer, space, seeds)
    rows = []
    done = 0
    while done < n_trials:
        k = min(trials_per_batch, n_trials - done)
        trials = [study.ask() for _ in range(k)]
        params = []
        for t in trials:
            n_max = t.suggest_int("n_max", space.n_max_low, space.n_max_high)
            d = t.suggest_float("d", space.d_low, space.d_high, log=True)
            params.append((n_max, d))
        # Pad to a fixed trial count so every call reuses the one compiled program.
        padded = params + [params[-1]] * (trials_per_batch - k)
        variants = TargetParams(
            n_max=jnp.asarray([p[0] for p in padded], jnp.int32),
            decay=jnp.asarray([decay_to_updates(config, p[1]) for p in padded], jnp.float32))
        returns = run(variants, config.seed + len(study.trials))
        for t, (n_max, d), r in zip(trials, params, returns, strict=True):
            value = objective_value(r, final_weight)
            if not math.isfinite(value):
                study.tell(t, state=optuna.trial.TrialState.FAIL)
                continue
            study.tell(t, value)
            row = dict(trial=t.number, n_max=n_max, d=d, d_updates=decay_to_updates(config, d),
                       objective=value, final_return=float(np.mean(r[:, -1])),
                       auc=area_under_curve(r))
            rows.append(row)
            log(f"trial {t.number}: n_max={n_max} d={d:.4g} objective={value:.2f}")
        done += k
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = study.best_trial if complete else None
    study_rows = [dict(trial=t.number, n_max=t.params["n_max"], d=t.params["d"], objective=t.value)
                  for t in complete]
    return dict(best_params=best.params if best else {}, best_value=best.value if best else math.nan,
                trials=rows, study_trials=study_rows, total_trials=len(study.trials),
                storage=storage, study_name=study_name)


def compare_with_fixed(config, *, agent: str, space: SearchSpace, seeds: int, n_max: int,
                       d: float, fixed_ns, final_weight: float = 0.5,
                       base_seed: int = 1_000_003) -> list[dict]:
    """A held-out check of a study's best ``(n_max, d)``: the adaptive target against fixed n on
    the *same fresh seeds* (none used by the study's trials), all in one compiled call.

    A fixed n is the adaptive target with ``n_max = n`` and ``d = inf`` (paper Eq. 7 then gives
    n for every age), so every row is data for the same program.  The best trial's own objective
    is optimistic (the maximum over noisy trials); this one is not.  Returns one row per variant
    with the objective, final return and AUC (means over seeds), the objective's standard error
    over seeds, and the fraction of seeds on which the adaptive row's objective is higher.
    """
    fixed_ns = [int(n) for n in fixed_ns]
    bad = [n for n in fixed_ns if not 1 <= n <= space.n_max_high]
    if bad:
        raise ValueError(f"fixed n {bad} outside [1, {space.n_max_high}] (the compiled window: "
                         "the search space's largest n_max)")
    _, make_trainer = make_agent(agent)
    _, run = make_batch_runner(config, make_trainer, space, seeds)
    names = [f"adaptive n_max={n_max} d={d:.4g}"] + [f"n={n}" for n in fixed_ns]
    variants = TargetParams(
        n_max=jnp.asarray([n_max] + fixed_ns, jnp.int32),
        decay=jnp.asarray([decay_to_updates(config, d)] + [math.inf] * len(fixed_ns), jnp.float32))
    returns = run(variants, base_seed + config.seed)  # [variants, seeds, evaluations]
    per_seed = np.asarray([[objective_value(r[s:s + 1], final_weight) for s in range(r.shape[0])]
                           for r in returns])
    rows = []
    for name, r, obj in zip(names, returns, per_seed, strict=True):
        rows.append(dict(variant=name, objective=float(obj.mean()),
                         objective_se=float(obj.std(ddof=1) / np.sqrt(len(obj))) if len(obj) > 1 else math.nan,
                         final_return=float(np.mean(r[:, -1])), auc=area_under_curve(r),
                         adaptive_wins=float(np.mean(per_seed[0] > obj)), seeds=len(obj)))
    return rows
