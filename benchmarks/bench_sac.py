"""SAC side by side: brax 0.14.2's own SAC, ours (n = 1, adaptive), the simulator floor, seed
batching, and the cost of one gradient update per target (n = 1, adaptive n_max 32 / 128,
Retrace 32, with the target's network forward passes counted).

Full run (GPU; brax's halfcheetah configuration: 128 envs, batch 512, 64 gradient updates per
iteration, lr 6e-4, gamma 0.99, normalised observations, 300k steps):

    python benchmarks/bench_sac.py --out benchmarks/results/sac

Quick check (CPU, a few minutes; gymnax Pendulum-v1, brax's SAC runs on it through a small brax
Env wrapper so both agents see the same env):

    python benchmarks/bench_sac.py --quick --out /tmp/bench_sac

Writes ``results.json`` and ``results.csv`` to ``--out`` and prints a markdown table.  Semantics:
brax's ``grad_updates_per_step`` is the number of SGD steps per *vector* env step (all
``num_envs`` envs), the same as our ``--updates-per-iter``; 64 / 128 = 0.5 updates per env step.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "benchmarks"):  # the package, and profile_program for --profile-updates
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from anstep_jax import envs as envs_lib  # noqa: E402
from anstep_jax.agents import sac  # noqa: E402
from anstep_jax.config import ConfigError  # noqa: E402


# ---------------------------------------------------------------------------- jax >= 0.11 shim
def install_brax_shim() -> list[str]:
    """brax 0.14.2 calls ``jax.device_put_replicated`` / ``jax.device_put_sharded``, removed in
    jax 0.11.  Define replacements on the ``jax`` module (this process only) where missing."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    def _sharding(devices):
        return NamedSharding(Mesh(np.array(devices), ("d",)), PartitionSpec("d"))

    def device_put_replicated(x, devices):
        sh = _sharding(devices)
        return jax.tree.map(lambda v: jax.device_put(jnp.stack([jnp.asarray(v)] * len(devices)), sh), x)

    def device_put_sharded(shards, devices):
        sh = _sharding(devices)
        return jax.tree.map(lambda *vs: jax.device_put(jnp.stack([jnp.asarray(v) for v in vs]), sh),
                            *shards)

    patched = []
    for name, fn in (("device_put_replicated", device_put_replicated),
                     ("device_put_sharded", device_put_sharded)):
        try:
            getattr(jax, name)
        except AttributeError:
            setattr(jax, name, fn)
            patched.append(name)
    return patched


def gymnax_as_brax_env(name: str):
    """A brax ``Env`` over a gymnax continuous env (no auto-reset inside: brax wraps it)."""
    import gymnax
    from brax.envs.base import Env as BraxEnv
    from brax.envs.base import State

    genv, params = gymnax.make(name)
    low = float(jnp.min(genv.action_space(params).low))
    high = float(jnp.max(genv.action_space(params).high))
    obs_size = int(genv.observation_space(params).shape[0])
    act_size = int(genv.action_space(params).shape[0])

    class GymnaxBrax(BraxEnv):
        def reset(self, rng):
            obs, s = genv.reset_env(rng, params)
            z = jnp.zeros(())
            return State(pipeline_state=s, obs=obs, reward=z, done=z, metrics={}, info={})

        def step(self, state, action):
            a = low + 0.5 * (jnp.clip(action, -1, 1) + 1.0) * (high - low)
            obs, s, r, done, _ = genv.step_env(jax.random.PRNGKey(0), state.pipeline_state, a, params)
            return state.replace(pipeline_state=s, obs=obs, reward=jnp.asarray(r, jnp.float32).reshape(()),
                                 done=jnp.asarray(done, jnp.float32).reshape(()) * 0.0)

        @property
        def observation_size(self):
            return obs_size

        @property
        def action_size(self):
            return act_size

        @property
        def backend(self):
            return "gymnax"

    return GymnaxBrax(), int(params.max_steps_in_episode)


# ---------------------------------------------------------------------------- pieces
def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t


def run_brax_sac(a) -> dict:
    patched = install_brax_shim()
    import functools

    from brax.training.agents.sac import networks as brax_sac_networks
    from brax.training.agents.sac import train as brax_sac

    if a.env in envs_lib.BRAX_ENVS:
        from anstep_jax import envs_brax

        env, episode = envs_brax.make_brax_env(a.env), a.episode_length
    else:
        env, episode = gymnax_as_brax_env(a.env)
    times, returns = [], []
    t0 = time.perf_counter()

    def progress(step, metrics):
        times.append((int(step), time.perf_counter() - t0))
        if "eval/episode_reward" in metrics:
            returns.append((int(step), float(metrics["eval/episode_reward"])))
        print(f"  brax SAC: step {int(step)} at {times[-1][1]:.1f} s, eval "
              f"{metrics.get('eval/episode_reward', float('nan')):.1f}", flush=True)

    brax_sac.train(
        environment=env, num_timesteps=a.steps, episode_length=episode, num_envs=a.num_envs,
        num_eval_envs=a.eval_episodes, learning_rate=a.lr, discounting=a.gamma, seed=0,
        batch_size=a.batch_size, num_evals=a.brax_evals or a.num_evals, normalize_observations=True,
        reward_scaling=1.0, tau=0.005, min_replay_size=a.learning_starts,
        max_replay_size=a.buffer_size, grad_updates_per_step=a.updates_per_iter,
        deterministic_eval=True, progress_fn=progress, max_devices_per_host=1,
        network_factory=functools.partial(brax_sac_networks.make_sac_networks,
                                          hidden_layer_sizes=(a.hidden,) * 2),
    )
    wall = time.perf_counter() - t0
    # Throughput between the first evaluation after training began and the last.
    sps = math.nan
    if len(times) >= 3:
        (s1, t1), (s2, t2) = times[1], times[-1]
        sps = (s2 - s1) / max(t2 - t1, 1e-9)
    return dict(name="brax SAC (1-step)", wall_s=wall, env_steps=a.steps, steps_per_s=sps,
                first_eval_s=times[1][1] if len(times) > 1 else math.nan,
                final_return=returns[-1][1] if returns else math.nan, shim=",".join(patched) or "none")


def our_config(a, **kw) -> sac.SACConfig:
    base = dict(env=a.env, episode_length=a.episode_length, num_envs=a.num_envs,
                batch_size=a.batch_size, updates_per_iter=a.updates_per_iter, lr=a.lr,
                gamma=a.gamma, buffer_size=a.buffer_size, learning_starts=a.learning_starts,
                # Chunks of whole iterations that cover --steps in exactly --num-evals chunks.
                steps=a.steps, eval_every=a.num_envs * math.ceil(a.steps / a.num_evals / a.num_envs),
                eval_episodes=a.eval_episodes, hidden=a.hidden, progress=False,
                n_max=32, decay=a.decay, decay_unit=a.decay_unit, target_entropy_scale=a.target_entropy_scale)
    base.update(kw)
    return sac.SACConfig(**base)


def run_ours(a, name, seeds=1, **kw) -> dict:
    cfg = our_config(a, **kw)
    trainer = sac.make_trainer(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    variant = trainer.variant
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None)))
    chunk_fn = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None, None)), donate_argnums=0)
    t0 = time.perf_counter()
    state = init(keys, variant)
    compiled = chunk_fn.lower(state, variant, jnp.int32(0)).compile()  # compile apart from the run
    compile_s = time.perf_counter() - t0
    print(f"  {name}: compiled in {compile_s:.1f} s", flush=True)
    t_run = time.perf_counter()
    chunk_times, evals = [], []
    for c in range(trainer.num_chunks):
        t = time.perf_counter()
        state, m = compiled(state, variant, jnp.int32(c))
        jax.block_until_ready(m)
        chunk_times.append(time.perf_counter() - t)
        evals.append(float(np.mean(np.asarray(m["eval_return"]))))
        n_eff = float(np.mean(np.asarray(m["mean_n_effective"])))
        print(f"  {name}: chunk {c + 1}/{trainer.num_chunks} in {chunk_times[-1]:.1f} s "
              f"(at {time.perf_counter() - t0:.1f} s), eval {evals[-1]:.1f} of the policy at "
              f"{int(np.max(np.asarray(m['eval_env_steps'])))} steps", flush=True)
    run_s = time.perf_counter() - t_run
    steps = trainer.steps_per_chunk * trainer.num_chunks
    # Env steps per second of the whole run after compilation, evaluations included (as brax's).
    return dict(name=name, wall_s=time.perf_counter() - t0, env_steps=steps,
                steps_per_s=steps * seeds / run_s, first_eval_s=compile_s, final_return=evals[-1],
                seeds=seeds, mean_n_effective=n_eff, run_s=run_s,
                chunk_s=";".join(f"{x:.2f}" for x in chunk_times))


def run_floor(a) -> list[dict]:
    """Random actions through our adapter (with fresh resets), and the raw brax step, 100-step
    scans. ``--floor-envs`` times the adapter at several env counts in one process (e.g. 128 and
    144: a lockstep chunk's 128 training and 16 evaluation envs); ``--floor-raw 0`` skips the raw
    brax step, whose compilation costs as much again."""
    rows = []
    env = sac.make_env_for(our_config(a))
    counts = a.floor_envs or [a.num_envs]
    n = counts[0]
    T = 100

    def make_adapter_roll(n):
        @jax.jit
        def adapter_roll(state, key):
            def body(s, k):
                k1, k2 = jax.random.split(k)
                act = jax.random.uniform(k1, (n, env.num_actions), minval=env.action_low,
                                         maxval=env.action_high)
                s, st = jax.vmap(env.step)(jax.random.split(k2, n), s, act)
                return s, st.reward
            return jax.lax.scan(body, state, jax.random.split(key, T))
        return adapter_roll

    def floor_row(name, roll, state, reps=5, n=n):
        """Compile (first call), then the mean time of ``reps`` rolls of T batched steps."""
        (state, _), c = timed(roll, state, jax.random.PRNGKey(1))
        t = time.perf_counter()
        for i in range(reps):
            state, r = roll(state, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(r)
        dt = (time.perf_counter() - t) / reps
        return dict(name=name, wall_s=dt, env_steps=n * T, steps_per_s=n * T / dt, first_eval_s=c,
                    final_return=math.nan)

    for count in counts:
        _, state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), count))
        suffix = f" ({count} envs)" if len(counts) > 1 else ""
        rows.append(floor_row("simulator: our adapter, random actions" + suffix,
                              make_adapter_roll(count), state, n=count))
    if env.family == "brax" and a.floor_raw:
        from anstep_jax import envs_brax

        benv = envs_brax.make_brax_env(a.env)

        @jax.jit
        def raw_roll(bs, key):
            def body(s, k):
                act = jax.random.uniform(k, (n, env.num_actions), minval=-1, maxval=1)
                s = jax.vmap(benv.step)(s, act)
                return s, s.reward
            return jax.lax.scan(body, bs, jax.random.split(key, T))

        bs = jax.jit(jax.vmap(benv.reset))(jax.random.split(jax.random.PRNGKey(0), n))
        rows.append(floor_row("simulator: raw brax step (no reset)", raw_roll, bs))
    return rows


UPDATE_VARIANTS = [("n=1", dict(target="nstep", n=1)),
                   ("adaptive n_max=32", dict(target="adaptive", n_max=32)),
                   ("adaptive n_max=128", dict(target="adaptive", n_max=128)),
                   ("retrace T=32", dict(target="retrace", trace_length=32)),
                   # SACConfig.flat_optimizer: the same updates with each network's Adam on one vector
                   ("n=1 flat-optimizer", dict(target="nstep", n=1, flat_optimizer=True)),
                   ("adaptive n_max=32 flat-optimizer", dict(target="adaptive", n_max=32, flat_optimizer=True))]


def slug(name: str) -> str:
    """A folder name for a variant label (``"adaptive n_max=32"`` -> ``adaptive_n_max_32``)."""
    return "".join(c if c.isalnum() else "_" for c in name).strip("_")


def profile_updates(out: Path, many, state, variant, updates: int, untraced_s: float) -> None:
    """A profiler trace of one more call of the timed scan of ``updates`` SAC updates, summarised
    as ``profile_program.py`` does (per device line: kernels per update, busy fraction of the
    traced span, the largest kernels): is the ~130 us update launch-bound (the device idles
    between small kernels) or busy? ``untraced_s``: one untraced call's wall time. Writes
    ``profile.json``, ``profile.md`` (each kernel with the HLO op_name it comes from) and
    ``update.hlo.txt.gz`` under ``out``."""
    import shutil

    import profile_program

    out.mkdir(parents=True, exist_ok=True)
    trace_dir = out / "trace"
    traced_s, path = profile_program.trace_once(
        trace_dir, lambda: many(state, jax.random.PRNGKey(3), variant))
    if path is None:
        print(f"profile {out.name}: the profiler wrote no trace", flush=True)
        return
    # The optimised HLO of the traced scan (compiled once more, not run), so each kernel of the
    # tables names the op it comes from.
    hlo = many.lower(state, jax.random.PRNGKey(3), variant).compile().as_text()
    with gzip.open(out / "update.hlo.txt.gz", "wt") as f:
        f.write(hlo)
    lines = profile_program.annotate(profile_program.summarise_trace(path, updates),
                                     profile_program.kernel_sources(hlo))
    dev = jax.devices()[0]
    meta = dict(device=f"{dev.platform}:{dev.device_kind}", jax=jax.__version__,
                date=time.strftime("%Y-%m-%d"), config=f"bench_sac updates: {out.name}", rows=1,
                iterations=updates, chunk_s=traced_s, untraced_chunk_s=untraced_s,
                traced="updates in the traced scan", command="bench_sac.py " + " ".join(sys.argv[1:]))
    (out / "profile.json").write_text(json.dumps(dict(meta=meta, lines=lines), indent=1))
    md = profile_program.markdown(meta, lines, traced=meta["traced"])
    (out / "profile.md").write_text(md)
    print(md, flush=True)
    shutil.rmtree(trace_dir, ignore_errors=True)


def run_update_costs(a) -> list[dict]:
    """Seconds per gradient update for each target on a full synthetic buffer: ``update:`` rows
    time a scan of the keyed ``Learner.update`` (``--update-reps`` of them; the rows of earlier
    sessions), ``learn:`` rows a scan of ``Learner.learn`` (``updates_per_iter`` updates a call,
    their random numbers drawn up front, as a training iteration runs them; ``--profile-updates``
    traces this one)."""
    rows = []
    variants = [v for v in UPDATE_VARIANTS if v[0] in a.update_variants]
    K = a.update_reps
    for name, kw in variants:
        cfg = our_config(a, **kw)
        learner = sac.make_learner(cfg)
        tr = learner.trainer
        state = jax.jit(tr.init)(jax.random.PRNGKey(0), tr.variant)
        buf = state.buffer
        rng = np.random.default_rng(0)
        data = {k: jnp.asarray(rng.normal(size=v.shape).astype(np.float32)).astype(v.dtype)
                if v.dtype != jnp.bool_ else jnp.zeros(v.shape, bool) for k, v in buf.data.items()}
        data["action"] = jnp.tanh(data["action"])
        data["truncated"] = jnp.zeros_like(data["truncated"]).at[:, 999::1000].set(True)
        state = state.replace(buffer=buf.replace(data=data, size=jnp.int32(buf.capacity)),
                              update_count=jnp.int32(10_000))

        def many_updates(state, key, variant, update=learner.update):
            def body(s, step_key):
                s, m = update(s, variant, step_key)
                return s, m["loss"]

            return jax.lax.scan(body, state, jax.random.split(key, K))

        # What a training iteration runs: Learner.learn, updates_per_iter updates with their random
        # numbers drawn before the update loop (the keyed update above draws them inside it).
        learns = max(K // cfg.updates_per_iter, 1)

        def many_learns(state, key, variant, learn=learner.learn, learns=learns):
            def body(s, learn_key):
                s, m = learn(s, variant, learn_key)
                return s, m["loss"]

            return jax.lax.scan(body, state, jax.random.split(key, learns))

        for kind, fn, count in (("update", many_updates, K),
                                ("learn", many_learns, learns * cfg.updates_per_iter)):
            many = jax.jit(fn)
            (_, _), c = timed(many, state, jax.random.PRNGKey(1), tr.variant)
            (_, loss), dt = timed(many, state, jax.random.PRNGKey(2), tr.variant)
            if a.profile_updates and kind == "learn":
                profile_updates(Path(a.profile_updates) / slug(name), many, state, tr.variant,
                                count, dt)
            rows.append(dict(name=f"{kind}: {name}", wall_s=dt / count, env_steps=0,
                             steps_per_s=math.nan, first_eval_s=c, final_return=math.nan,
                             target_net_evals_per_sample=learner.target_evals,
                             us_per_update=1e6 * dt / count))
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny CPU run on Pendulum-v1")
    p.add_argument("--env", default=None)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--num-envs", type=int, default=None,
                   help="parallel envs (default brax's 128; 8 with --quick), e.g. 144 for the floor "
                        "of a lockstep chunk (128 training + 16 evaluation envs in one step)")
    p.add_argument("--floor-envs", default="", metavar="N,N",
                   help="the 'floor' part at each of these env counts, in one process (default: "
                        "--num-envs), e.g. 128,144 for what a lockstep chunk's 16 evaluation envs cost")
    p.add_argument("--floor-raw", type=int, default=1,
                   help="1: the 'floor' part also times the raw brax step (at the first count); 0: skip it")
    p.add_argument("--out", default="")
    p.add_argument("--skip", default="", help="comma list of parts to skip: brax,ours,adaptive,ours_more,floor,seeds,updates,overlap")
    p.add_argument("--order", default="floor,ours,brax,ours_more,seeds,updates",
                   help="comma list: the order the parts run in (cheap, most informative first); "
                        "'overlap' (not in the default) runs ours n=1 with SACConfig.overlap_updates "
                        "(updates on XLA's default stream), 'overlap_stream' the same with "
                        "update_stream=1 (a second CUDA stream only under XLA_FLAGS="
                        "--xla_gpu_experimental_stream_annotation=true; it aborted XLA's GPU "
                        "compiler on jax 0.11.2)")
    p.add_argument("--seed-steps", type=int, default=None, help="steps of the 1-vs-8-seed comparison")
    p.add_argument("--reset-every", type=int, default=16,
                   help="also run ours n=1 with SACConfig.reset_every=K (brax tasks; 0: skip the row)")
    p.add_argument("--brax-evals", type=int, default=0,
                   help="evaluations of brax's SAC (0: --num-evals); more give its rate sooner")
    p.add_argument("--eval-lockstep", type=int, default=1,
                   help="1: our runs step their evaluation episodes with the training envs "
                        "(SACConfig.eval_lockstep) and one extra n=1 row evaluates sequentially; "
                        "0: all sequential")
    p.add_argument("--num-evals", type=int, default=None,
                   help="evaluations per run; each is one whole episode of sequential env steps "
                        "(1000 MJX steps, ~20 s on halfcheetah), the same for brax and ours")
    p.add_argument("--update-variants", default=",".join(v[0] for v in UPDATE_VARIANTS),
                   help="comma list of the 'updates' part's targets (default all: %(default)s)")
    p.add_argument("--update-reps", type=int, default=None,
                   help="updates in the timed scan of the 'updates' part (200; 20 with --quick)")
    p.add_argument("--profile-updates", default="", metavar="DIR",
                   help="also trace one more call of each 'updates' variant's learn scan with the "
                        "profiler and write its summary (kernels per update, busy fraction) to "
                        "DIR/<variant>/")
    a = p.parse_args(argv)
    names = [v[0] for v in UPDATE_VARIANTS]
    a.update_variants = [x for x in a.update_variants.split(",") if x]
    bad = sorted(set(a.update_variants) - set(names))
    if bad or not a.update_variants:
        p.error(f"--update-variants: {'unknown ' + ', '.join(bad) if bad else 'none given'}; "
                f"choose from {', '.join(names)}")
    if a.update_reps is not None and a.update_reps < 1:
        p.error(f"--update-reps must be >= 1, got {a.update_reps}")
    if a.num_envs is not None and a.num_envs < 1:
        p.error(f"--num-envs must be >= 1, got {a.num_envs}")
    try:
        a.floor_envs = [int(x) for x in a.floor_envs.split(",") if x.strip()]
    except ValueError:
        p.error(f"--floor-envs must be a comma list of env counts, got {a.floor_envs!r}")
    if any(x < 1 for x in a.floor_envs):
        p.error(f"--floor-envs must be >= 1 each, got {a.floor_envs}")
    if a.quick:
        defaults = dict(env="Pendulum-v1", steps=4000, num_envs=8, batch_size=64, updates_per_iter=4,
                        buffer_size=8192, learning_starts=512, eval_episodes=4, num_evals=4,
                        hidden=32, episode_length=200, seed_steps=2000, update_reps=20)
    else:
        defaults = dict(env="halfcheetah", steps=300_000, num_envs=128, batch_size=512,
                        updates_per_iter=64, buffer_size=1_048_576, learning_starts=8192,
                        eval_episodes=128, num_evals=4, hidden=256, episode_length=1000,
                        seed_steps=30_000, update_reps=200)
    for k, v in defaults.items():
        if getattr(a, k, None) is None:
            setattr(a, k, v)
    a.lr, a.gamma, a.decay, a.decay_unit, a.target_entropy_scale = 6e-4, 0.99, 0.25, "buffer", 0.5
    skip = set(filter(None, a.skip.split(",")))
    rows = []
    print(f"devices: {jax.devices()}  env {a.env}  steps {a.steps}  "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}", flush=True)
    def add(new):
        new = new if isinstance(new, list) else [new]
        rows.extend(new)
        for r in new:
            print(r, flush=True)

    def part_brax():
        add(run_brax_sac(a))

    lockstep_requested = bool(a.eval_lockstep)
    if a.eval_lockstep:
        try:
            our_config(a, eval_lockstep=True).validate()
        except Exception as e:  # a chunk shorter than an episode: evaluate sequentially
            print(f"lockstep evaluation off: {e}", flush=True)
            a.eval_lockstep = 0

    lock = dict(eval_lockstep=bool(a.eval_lockstep))
    tag = ", lockstep eval" if a.eval_lockstep else ""

    def part_ours():
        add(run_ours(a, "ours n=1" + tag, target="nstep", n=1, **lock))

    def part_ours_more():
        if a.eval_lockstep:  # the same run with evaluations after each chunk, as brax does them
            add(run_ours(a, "ours n=1, sequential eval", target="nstep", n=1))
        add(run_ours(a, "ours adaptive (n_max 32)" + tag, target="adaptive", **lock))
        if a.reset_every and a.env in envs_lib.BRAX_ENVS:
            add(run_ours(a, f"ours n=1, resets pooled every {a.reset_every} steps" + tag,
                         target="nstep", n=1, reset_every=a.reset_every, **lock))

    def part_adaptive():  # the adaptive row of ours_more alone
        add(run_ours(a, "ours adaptive (n_max 32)" + tag, target="adaptive", **lock))

    def part_overlap():  # SACConfig.overlap_updates on the default stream
        add(run_ours(a, "ours n=1, updates beside the env step" + tag, target="nstep", n=1,
                     overlap_updates=True, **lock))

    def part_overlap_stream():  # the same, annotated for a second stream (needs XLA_FLAGS)
        add(run_ours(a, "ours n=1, updates beside the env step, stream 1" + tag, target="nstep",
                     n=1, overlap_updates=True, update_stream=1, **lock))

    def part_floor():
        add(run_floor(a))

    def part_seeds():
        b = argparse.Namespace(**vars(a))
        b.steps, b.num_evals = a.seed_steps, 2
        # Lockstep evaluation where the chunks are long enough (--seed-steps >= 2 x num_envs x
        # episode length, e.g. 256000 on halfcheetah): otherwise each chunk ends with a sequential
        # evaluation episode (1,000 latency-bound steps), which swamps a short run's training time.
        seed_lock = {}
        if lockstep_requested:
            try:
                our_config(b, eval_lockstep=True, eval_episodes=16).validate()
                seed_lock = dict(eval_lockstep=True, eval_episodes=16)
            except ConfigError as e:
                print(f"seeds: sequential evaluation ({e})", flush=True)
        kw = seed_lock or dict(eval_episodes=1)
        tag_s = ", lockstep eval" if seed_lock else ", sequential eval"
        for s in (1, 8):
            add(run_ours(b, f"ours n=1, {s} seed(s) vmapped, {b.steps} steps{tag_s}", seeds=s,
                         target="nstep", n=1, **kw))

    def part_updates():
        add(run_update_costs(a))

    parts = dict(brax=part_brax, ours=part_ours, adaptive=part_adaptive, ours_more=part_ours_more,
                 floor=part_floor, overlap=part_overlap, overlap_stream=part_overlap_stream,
                 seeds=part_seeds, updates=part_updates)
    order = [x for x in a.order.split(",") if x]
    unknown = sorted((skip | set(order)) - set(parts))
    if unknown:  # before any part runs
        p.error(f"unknown part(s) {unknown}; parts are {sorted(parts)}")
    t_start = time.perf_counter()
    for name in order:
        if name not in skip:
            print(f"== part {name} (at {time.perf_counter() - t_start:.1f} s)", flush=True)
            parts[name]()

    ref = next((r["steps_per_s"] for r in rows if r["name"].startswith("brax SAC")), math.nan)
    floor = next((r["steps_per_s"] for r in rows if r["name"].startswith("simulator: our")), math.nan)
    upd1 = {kind: next((r["wall_s"] for r in rows if r["name"] == f"{kind}: n=1"), math.nan)
            for kind in ("update", "learn")}
    print(f"\n### SAC benchmark: {a.env}, {a.num_envs} envs, batch {a.batch_size}, "
          f"{a.updates_per_iter} updates/iter, {a.steps} steps; {jax.devices()[0].device_kind}\n")
    print("| run | wall s | first chunk / compile s | env steps/s | vs brax SAC | vs simulator | final eval | us/update | vs n=1 | target fwd/sample |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sps = r["steps_per_s"]
        us = r.get("us_per_update", math.nan)
        print(f"| {r['name']} | {r['wall_s']:.4g} | {r['first_eval_s']:.3g} | {sps:.4g} | "
              f"{sps / ref:.2f} | {sps / floor:.3f} | {r['final_return']:.1f} | {us:.4g} | "
              f"{(r['wall_s'] / upd1[r['name'].split(':')[0]]) if us == us else math.nan:.2f} | {r.get('target_net_evals_per_sample', '')} |")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        meta = dict(device=str(jax.devices()[0]), device_kind=jax.devices()[0].device_kind,
                    jax=jax.__version__, host=platform.node(), date=time.strftime("%Y-%m-%d %H:%M"),
                    argv=sys.argv, config={k: v for k, v in vars(a).items()},
                    matmul_precision=os.environ.get("JAX_DEFAULT_MATMUL_PRECISION", "default"))
        (out / "results.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=1, default=str))
        keys = sorted({k for r in rows for k in r})
        with open(out / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        print(f"\nwrote {out / 'results.json'} and {out / 'results.csv'}")


if __name__ == "__main__":
    main()
