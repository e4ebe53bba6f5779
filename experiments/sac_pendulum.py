"""SAC on gymnax Pendulum-v1: the issue's bar, "mean evaluation return >= -200 within 20k
environment steps for most seeds".  Seeds are vmapped into one program.

    python experiments/sac_pendulum.py --seeds 4 --steps 20000 --target nstep --n 1
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from anstep_jax.agents import sac
from anstep_jax.config import ConfigError


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--updates-per-iter", type=int, default=4)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--eval-every", type=int, default=2000)
    p.add_argument("--target", default="nstep")
    p.add_argument("--n", type=int, default=1)
    p.add_argument("--n-max", type=int, default=8)
    p.add_argument("--decay", type=float, default=0.25)
    p.add_argument("--decay-unit", default="buffer")
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--bar", type=float, default=-200.0)
    p.add_argument("--json", default="")
    a = p.parse_args(argv)
    cfg = sac.SACConfig(
        env="Pendulum-v1", steps=a.steps, num_envs=a.num_envs, updates_per_iter=a.updates_per_iter,
        batch_size=a.batch_size, lr=a.lr, learning_starts=a.learning_starts, eval_every=a.eval_every,
        buffer_size=max(a.steps, 1000), target=a.target, n=a.n, n_max=a.n_max, decay=a.decay,
        decay_unit=a.decay_unit, hidden=a.hidden, eval_episodes=8, seeds=a.seeds,
    )
    try:
        cfg.validate()
    except ConfigError as e:
        p.error(str(e))  # one line, exit 2, before anything is compiled
    trainer = sac.make_trainer(cfg)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.seeds)
    train = jax.jit(jax.vmap(trainer.train))
    t0 = time.time()
    compiled = train.lower(keys).compile()
    t1 = time.time()
    _, m = compiled(keys)
    jax.block_until_ready(m)
    t2 = time.time()
    ev = np.asarray(m["eval_return"])  # [seeds, chunks]
    steps = np.asarray(m["env_steps"])[0]
    for i, s in enumerate(steps):
        print(f"steps {int(s):6d}  eval " + " ".join(f"{x:8.1f}" for x in ev[:, i])
              + f"   n_eff {float(np.mean(np.asarray(m['mean_n_effective'])[:, i])):.2f}"
              + f"  alpha {float(np.mean(np.asarray(m['alpha'])[:, i])):.3f}")
    best = ev.max(axis=1)
    final = ev[:, -1]
    hit = int(np.sum(final >= a.bar))
    print(f"compile {t1 - t0:.1f}s  run {t2 - t1:.1f}s  ({a.seeds} seeds x {int(steps[-1])} steps)")
    print(f"final eval per seed {np.round(final, 1).tolist()}  mean {final.mean():.1f}; "
          f"seeds with final >= {a.bar}: {hit}/{a.seeds}; best per seed {np.round(best, 1).tolist()}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(args=vars(a), eval_return=ev.tolist(), env_steps=steps.tolist(),
                           compile_s=t1 - t0, run_s=t2 - t1), f, indent=1)
    return ev


if __name__ == "__main__":
    main()
