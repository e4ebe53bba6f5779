"""Run directories: validate, compile once, train in jitted chunks, write metrics, checkpoint, resume.

A run of ``S`` seeds and ``V`` target variants is one vmapped program over ``S * V`` rows (variants
differ only in data: fixed n, n_max, decay).  Between jitted chunks (one chunk per evaluation) the
host appends to ``metrics.csv``, prints progress, checks for non-finite values and saves orbax
checkpoints of the *whole* training state of every row (parameters, optimiser states, replay buffer
with its stamps, environment states, RNG keys, counters).

Layout of ``--out DIR``::

    config.json      resolved config (every default), variants, library versions
    metrics.csv      one row per evaluation point, seed and variant
    summary.json     final returns per seed, env steps, wall time, steps/s, checkpoint ended on
    curve.png        learning curves (mean and 95% bootstrap band over seeds)
    checkpoints/     orbax CheckpointManager directory (atomic saves, last --keep kept)
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from anstep_jax.agents.common import TargetParams, Trainer, stack_variants
from anstep_jax.config import ConfigError

RUN_FILES = ("config.json", "metrics.csv", "summary.json", "curve.png")
METRIC_COLUMNS = (
    "chunk", "env_steps", "seed", "variant", "eval_return", "train_return", "mean_n_effective",
    "mean_policy_age", "loss", "q_mean", "updates", "sps", "wall_s",
)


class NonFiniteError(RuntimeError):
    """Training produced NaN/inf; the last good checkpoint is kept."""


@dataclass(frozen=True)
class Variant:
    """A labelled target variant (data shared by one program)."""

    label: str
    params: TargetParams


def library_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("jax", "jaxlib", "flax", "optax", "chex", "orbax.checkpoint", "gymnax", "brax",
                 "mujoco", "numpy"):
        try:
            mod = __import__(name, fromlist=["__version__"])
            out[name] = str(getattr(mod, "__version__", "?"))
        except Exception:  # noqa: BLE001 - versions are informational
            pass
    out["backend"] = jax.default_backend()
    out["devices"] = ", ".join(d.device_kind for d in jax.devices())
    return out


def _json_default(x):
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def _clean_for_json(obj):
    if isinstance(obj, float) and (math.isinf(obj) or math.isnan(obj)):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _clean_for_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean_for_json(v) for v in obj]
    return obj


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temp file + rename), so a crash never leaves half a file."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean_for_json(obj), indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)


def prepare_out_dir(out: str, resume: bool, overwrite: bool) -> Path:
    """Check ``--out`` before anything is compiled or written; raise ConfigError on misuse."""
    if not out:
        raise ConfigError("--out DIR is required")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {out} exists and is not a directory")
    holds_run = path.is_dir() and any((path / f).exists() for f in ("config.json", "checkpoints"))
    if resume and not holds_run:
        raise ConfigError(f"--resume: {out} holds no run to resume")
    if holds_run and not (resume or overwrite):
        raise ConfigError(
            f"--out {out} already holds a run; pass --resume to continue it or --overwrite to replace it"
        )
    return path


def _clear_run(path: Path) -> None:
    for f in RUN_FILES:
        (path / f).unlink(missing_ok=True)
    shutil.rmtree(path / "checkpoints", ignore_errors=True)


def _checkpoint_manager(path: Path, keep: int):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
    return ocp.CheckpointManager((path / "checkpoints").absolute(), options=options)


def _save(manager, chunk_done: int, state) -> None:
    import orbax.checkpoint as ocp

    manager.save(chunk_done, args=ocp.args.StandardSave(state))
    manager.wait_until_finished()


def _restore(manager, abstract_state):
    import orbax.checkpoint as ocp

    step = manager.latest_step()
    if step is None:
        return None, 0
    state = manager.restore(step, args=ocp.args.StandardRestore(abstract_state))
    return state, int(step)


def _read_metrics(path: Path, upto_chunk: int) -> list[dict[str, str]]:
    f = path / "metrics.csv"
    if not f.exists():
        return []
    with f.open() as fh:
        return [row for row in csv.DictReader(fh) if int(row["chunk"]) < upto_chunk]


def _write_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path / "metrics.csv.tmp"
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=METRIC_COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path / "metrics.csv")


def _fmt_time(s: float) -> str:
    s = max(0, int(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def default_variants(trainer: Trainer, config) -> list[Variant]:
    label = {"nstep": f"n={config.n}", "adaptive": f"adaptive(n_max={config.n_max},d={config.decay:g})",
             "retrace": f"retrace(T={config.trace_length})"}[config.target]
    return [Variant(label, trainer.variant)]


def run(
    agent_name: str,
    config,
    make_trainer,
    variants: list[Variant] | None = None,
    window: int | None = None,
    log=None,
) -> dict[str, Any]:
    """Train ``config.seeds`` seeds of every variant in one vmapped program; return the summary.

    Raises ConfigError (before compiling or writing) for bad input and NonFiniteError for NaNs.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    config.validate()
    out = prepare_out_dir(config.out, config.resume, config.overwrite)
    trainer: Trainer = make_trainer(config, window)
    variants = variants or default_variants(trainer, config)
    num_seeds, num_variants = config.seeds, len(variants)
    rows_n = num_seeds * num_variants
    resolved = dict(
        agent=agent_name,
        config=config.to_dict(),
        variants=[dict(label=v.label, n_max=int(v.params.n_max), decay=float(v.params.decay))
                  for v in variants],
        window=trainer.window,
        versions=library_versions(),
    )
    if config.resume:
        old = json.loads((out / "config.json").read_text())
        ignore = {"resume", "overwrite", "progress", "out", "config"}
        diff = sorted(k for k in set(old["config"]) | set(resolved["config"])
                      if k not in ignore and old["config"].get(k) != _clean_for_json(resolved["config"]).get(k))
        if diff or old.get("variants") != resolved["variants"]:
            raise ConfigError(f"--resume: config differs from the run in {config.out} in {', '.join(diff) or 'variants'}")
    elif config.overwrite:
        _clear_run(out)

    # Row r of the batch is seed r % S of variant r // S.
    keys = jnp.stack([jax.random.PRNGKey(config.seed + r % num_seeds) for r in range(rows_n)])
    batch_variants = stack_variants([variants[r // num_seeds].params for r in range(rows_n)])
    init_fn = jax.jit(jax.vmap(trainer.init))
    chunk_fn = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, 0, None)), donate_argnums=0)

    out.mkdir(parents=True, exist_ok=True)
    manager = _checkpoint_manager(out, config.keep)
    start_chunk, rows = 0, []
    t0 = time.time()
    if config.resume:
        abstract = jax.eval_shape(init_fn, keys, batch_variants)
        state, start_chunk = _restore(manager, abstract)
        if state is None:
            state, start_chunk = init_fn(keys, batch_variants), 0
        rows = _read_metrics(out, start_chunk)
        log(f"resuming {config.out} after evaluation {start_chunk}/{trainer.num_chunks}")
    else:
        state = init_fn(keys, batch_variants)
    write_json(out / "config.json", resolved)
    _write_metrics(out, rows)

    ckpt_every = config.checkpoint_every or trainer.num_chunks
    last_saved = start_chunk if start_chunk else None
    compile_s = None
    run_t0 = time.time()
    steps_timed, timed_s = 0, 0.0
    status = "complete"
    last = None
    for chunk in range(start_chunk, trainer.num_chunks):
        tc = time.time()
        state, metrics = chunk_fn(state, batch_variants, chunk)
        metrics = jax.device_get(metrics)
        dt = time.time() - tc
        if compile_s is None:
            compile_s = dt
        else:
            steps_timed += trainer.steps_per_chunk
            timed_s += dt
        sps = trainer.steps_per_chunk / dt
        finite = np.asarray(metrics["finite"]).astype(bool)
        if not finite.all():
            bad = int(np.argmin(finite))
            status = "nonfinite"
            msg = (f"non-finite loss, Q values or parameters at env step "
                   f"{int(np.asarray(metrics['env_steps'])[bad])} (evaluation {chunk + 1}), seed "
                   f"{config.seed + bad % num_seeds}, variant {variants[bad // num_seeds].label}; "
                   f"kept the last good checkpoint ({last_saved})")
            _finish(out, config, trainer, variants, rows, run_t0, compile_s, steps_timed, timed_s,
                    last_saved, status, msg)
            raise NonFiniteError(msg)
        for r in range(rows_n):
            rows.append({
                "chunk": chunk, "seed": config.seed + r % num_seeds, "variant": variants[r // num_seeds].label,
                **{k: _scalar(metrics[k][r]) for k in METRIC_COLUMNS if k in metrics},
                "sps": round(sps, 1), "wall_s": round(time.time() - run_t0, 2),
            })
        _write_metrics(out, rows)
        done = chunk + 1
        if done % ckpt_every == 0 or done == trainer.num_chunks:
            _save(manager, done, state)
            last_saved = done
        last = metrics
        if config.progress:
            ev = np.asarray(metrics["eval_return"], np.float64)
            rate = (steps_timed / timed_s) if timed_s > 0 else sps
            eta = (trainer.num_chunks - done) * trainer.steps_per_chunk / max(rate, 1e-9)
            steps_now = int(np.asarray(metrics["env_steps"])[0])
            log(f"[{agent_name} {config.env}] {steps_now}/{trainer.num_chunks * trainer.steps_per_chunk} "
                f"steps ({100 * done / trainer.num_chunks:.0f}%) | {rate:,.0f} steps/s per seed x {rows_n} | "
                f"eval {np.mean(ev):.1f} (min {np.min(ev):.1f}, max {np.max(ev):.1f}) | "
                f"n_eff {np.mean(metrics['mean_n_effective']):.2f} | ETA {_fmt_time(eta)}")
    del last
    manager.close()
    summary = _finish(out, config, trainer, variants, rows, run_t0, compile_s, steps_timed, timed_s,
                      last_saved, status, None)
    summary["state"] = state
    summary["wall_total_s"] = time.time() - t0
    return summary


def _scalar(x):
    x = np.asarray(x).item()
    return round(x, 6) if isinstance(x, float) else x


def _finish(out, config, trainer, variants, rows, run_t0, compile_s, steps_timed, timed_s,
            last_saved, status, message):
    num_seeds = config.seeds
    final_chunk = max((int(r["chunk"]) for r in rows), default=-1)
    per_variant = {}
    for v in variants:
        finals = [float(r["eval_return"]) for r in rows
                  if r["variant"] == v.label and int(r["chunk"]) == final_chunk]
        per_variant[v.label] = finals
    wall = time.time() - run_t0
    first = variants[0].label
    sps_seed = steps_timed / timed_s if timed_s > 0 else None
    summary = dict(
        status=status,
        message=message,
        final_return=per_variant[first],
        final_return_by_variant=per_variant,
        env_steps=int(rows[-1]["env_steps"]) if rows else 0,
        wall_s=round(wall, 2),
        compile_and_first_chunk_s=None if compile_s is None else round(compile_s, 2),
        sps=None if sps_seed is None else round(sps_seed * num_seeds * len(variants), 1),
        sps_per_seed=None if sps_seed is None else round(sps_seed, 1),
        seeds=num_seeds,
        variants=[v.label for v in variants],
        checkpoint=last_saved,
        evaluations_done=final_chunk + 1,
        evaluations_total=trainer.num_chunks,
    )
    write_json(out / "summary.json", summary)
    try:
        from anstep_jax import plotting

        plotting.plot_curves([out], out / "curve.png", title=f"{config.env}")
    except Exception as e:  # noqa: BLE001 - a plot must never lose a run's results
        print(f"warning: could not draw curve.png: {e}", file=sys.stderr)
    return summary


def config_replace(config, **kw):
    return dataclasses.replace(config, **kw)
