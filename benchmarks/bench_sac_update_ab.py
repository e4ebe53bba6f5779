"""A/B: SAC's ``updates_per_iter`` gradient updates of this checkout against ``sac.py`` (with its
``networks.py`` and ``buffer.py``) at an earlier git revision, and the kernel count of one update.

Both run in one process on the same state (a synthetic full buffer): the old side is the scan
``common.learn_if`` runs (``update`` over ``split(key, updates_per_iter)``, mean metrics), the new
side ``Learner.learn``.  Timed as one jitted call per iteration (state donated), interleaved
old/new, median over ``--reps``.  Also prints the loop body's kernels by phase (CPU HLO, see
:mod:`hlo_kernels`) and the largest difference of the two final states.

    python benchmarks/bench_sac_update_ab.py --old-rev c0a1626            # halfcheetah, brax config
    python benchmarks/bench_sac_update_ab.py --old-rev c0a1626 --env Pendulum-v1
    python benchmarks/bench_sac_update_ab.py --field flat_optimizer       # this checkout, a boolean
                                                                          # SACConfig field off ("old") and on ("new")
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import hlo_kernels  # noqa: E402

from anstep_jax.agents import sac as new  # noqa: E402


def load_old(rev: str):
    """``sac.py`` at ``rev``, importing that revision's ``networks.py`` and ``buffer.py``."""
    tmp = Path(tempfile.mkdtemp())
    mods = {}
    for name in ("buffer", "networks", "sac"):
        path = "anstep_jax/agents/sac.py" if name == "sac" else f"anstep_jax/{name}.py"
        src = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True,
                             check=True, cwd=ROOT).stdout
        src = src.replace("from anstep_jax import buffer as buffer_lib", "import sac_old_buffer as buffer_lib")
        src = src.replace("from anstep_jax import networks\n", "import sac_old_networks as networks\n")
        file = tmp / f"sac_old_{name}.py"
        file.write_text(src)
        spec = importlib.util.spec_from_file_location(f"sac_old_{name}", file)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[f"sac_old_{name}"] = mod
        spec.loader.exec_module(mod)
        mods[name] = mod
    return mods["sac"], str(tmp / "sac_old_sac.py")


def filled_state(learner, seed=0):
    tr = learner.trainer
    state = jax.jit(tr.init)(jax.random.PRNGKey(seed), tr.variant)
    buf = state.buffer
    rng = np.random.default_rng(seed)
    data = {k: jnp.asarray(rng.normal(size=v.shape).astype(np.float32)).astype(v.dtype)
            if v.dtype != jnp.bool_ else jnp.zeros(v.shape, bool) for k, v in buf.data.items()}
    data["action"] = jnp.tanh(data["action"])
    data["truncated"] = jnp.zeros_like(data["truncated"]).at[:, 999::1000].set(True)
    return state.replace(buffer=buf.replace(data=data, size=jnp.int32(buf.capacity)),
                         update_count=jnp.int32(10_000))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    side = ap.add_mutually_exclusive_group(required=True)
    side.add_argument("--old-rev", help="'old' is sac.py at this git revision, 'new' this checkout")
    side.add_argument("--field", help="'old' and 'new' are this checkout with this boolean SACConfig "
                                      "field off and on (e.g. flat_optimizer)")
    ap.add_argument("--env", default="halfcheetah")
    ap.add_argument("--buffer-size", type=int, default=131_072)
    ap.add_argument("--target", default="nstep")
    ap.add_argument("--n", type=int, default=1)
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--batch", type=int, default=512,
                    help="small --hidden/--batch make the CPU run overhead-bound, like the GPU")
    ap.add_argument("--hlo-only", action="store_true")
    args = ap.parse_args(argv)
    kw = dict(env=args.env, num_envs=128, batch_size=args.batch, updates_per_iter=64,
              buffer_size=args.buffer_size, target=args.target, n=args.n, learning_starts=8192,
              hidden=args.hidden, lr=6e-4)
    if args.field:
        if not isinstance(getattr(new.SACConfig(), args.field, None), bool):
            ap.error(f"--field {args.field}: not a boolean SACConfig field")
        old, old_src = new, str(ROOT / "anstep_jax/agents/sac.py")
        learners = {"old": new.make_learner(new.SACConfig(**kw, **{args.field: False})),
                    "new": new.make_learner(new.SACConfig(**kw, **{args.field: True}))}
    else:
        old, old_src = load_old(args.old_rev)
        learners = {"old": old.make_learner(old.SACConfig(**kw)), "new": new.make_learner(new.SACConfig(**kw))}
    U = kw["updates_per_iter"]

    def old_learn(state, key, variant, update=learners["old"].update):
        s, m = jax.lax.scan(lambda s, k: update(s, variant, k), state, jax.random.split(key, U))
        return s, jax.tree.map(jnp.mean, m)

    def learn_of(learner):  # this checkout's Learner.learn, as (state, key, variant)
        return lambda state, key, variant: learner.learn(state, variant, key)

    fns = {"old": learn_of(learners["old"]) if args.field else old_learn, "new": learn_of(learners["new"])}
    srcs = {"old": old_src, "new": str(ROOT / "anstep_jax/agents/sac.py")}
    # one start for both sides (with --field, each side's own optimizer-state layout of it: the
    # parameters and the buffer are the same, since neither depends on the field's optimizer)
    starts = {name: filled_state(learners[name if args.field else "new"]) for name in ("old", "new")}
    variant = learners["new"].trainer.variant
    tables, compiled = [], {}
    for name in ("old", "new"):
        c = jax.jit(fns[name], donate_argnums=0).lower(starts[name], jax.random.PRNGKey(1), variant).compile()
        compiled[name] = c
        tables.append(hlo_kernels.count_loop(c.as_text(), srcs[name], trip=U))
    print(f"## kernels of one update (CPU HLO), {args.env}, target {args.target} n={args.n}\n")
    hlo_kernels.show(tables, ["old", "new"])
    if args.hlo_only:
        return
    copy = lambda s: jax.tree.map(jnp.copy, s)  # noqa: E731
    outs = {name: compiled[name](copy(starts[name]), jax.random.PRNGKey(1), variant) for name in ("old", "new")}
    diffs = [float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree.leaves(outs["old"][0].params), jax.tree.leaves(outs["new"][0].params), strict=True)]
    print(f"\nmax |old - new| over the parameters after {U} updates: {max(diffs):.3g}")
    print("metrics old:", {k: round(float(v), 5) for k, v in outs["old"][1].items()})
    print("metrics new:", {k: round(float(v), 5) for k, v in outs["new"][1].items()})
    states = {name: copy(starts[name]) for name in ("old", "new")}
    times = {"old": [], "new": []}
    for r in range(args.reps + 1):
        for name in (("old", "new") if r % 2 == 0 else ("new", "old")):
            t = time.perf_counter()
            states[name], m = compiled[name](states[name], jax.random.PRNGKey(r), variant)
            jax.block_until_ready((states[name], m))
            if r:
                times[name].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    print(f"\n{jax.devices()[0].device_kind}: {U} updates, median of {args.reps} interleaved: "
          f"old {1e3 * med['old']:.1f} ms, new {1e3 * med['new']:.1f} ms, "
          f"old/new {med['old'] / med['new']:.3f}; per update old {1e6 * med['old'] / U:.0f} us, "
          f"new {1e6 * med['new'] / U:.0f} us")


if __name__ == "__main__":
    main()
