"""DQN: config validation before compiling, one program for all variants, a tiny learning check."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anstep_jax import buffer as buffer_lib
from anstep_jax import run as run_lib
from anstep_jax.agents import dqn
from anstep_jax.agents.common import stack_variants, target_params
from anstep_jax.config import ConfigError

try:  # tests/ as a package, or tests/ on sys.path (pytest's default rootdir-less import)
    from tests import reference as ref
except ImportError:
    import reference as ref


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(env="Pong-v5"), "unknown env"),
        (dict(env="Pendulum-v1"), "continuous actions"),
        (dict(target="nstep", n=0), "--n must be >= 1"),
        (dict(n_max=0), "--n-max must be >= 1"),
        (dict(decay=0.0), "--decay must be > 0"),
        (dict(gamma=1.5), "--gamma must be in (0, 1]"),
        (dict(gamma=0.0), "--gamma must be in (0, 1]"),
        (dict(buffer_size=40, num_envs=10, n_max=8), "fewer than one window"),
        (dict(batch_size=20_000), "exceeds --buffer-size"),
        (dict(target="bogus"), "--target must be one of"),
        (dict(network="resnet"), "--network must be one of auto, mlp, conv, got 'resnet'"),
        (dict(decay_unit="seconds"), "--decay-unit must be one of updates, buffer"),
    ],
)
def test_bad_config_is_one_clear_line_before_compiling(kw, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")) as e:
        dqn.make_trainer(dqn.DQNConfig(**kw))
    assert "\n" not in str(e.value)


def _variants(config, specs):
    out = []
    for kw in specs:
        c = dataclasses.replace(config, **kw)
        out.append(target_params(c, c.buffer_size, c.updates_per_iter))
    return out


def test_fixed_and_adaptive_share_one_compiled_program():
    config = dqn.DQNConfig(steps=200, eval_every=100, num_envs=2, buffer_size=64, batch_size=8,
                           learning_starts=20, eval_episodes=1, n_max=4)
    trainer = dqn.make_trainer(config, window=4)
    chunk = jax.jit(trainer.run_chunk)
    state = trainer.init(jax.random.PRNGKey(0), trainer.variant)
    for v in _variants(config, [dict(target="nstep", n=1), dict(target="nstep", n=3),
                                dict(target="adaptive", n_max=4, decay=0.5)]):
        _, m = chunk(state, v, 1)
        assert np.isfinite(float(m["loss"]))
    assert chunk._cache_size() == 1


def test_nstep_variant_reports_its_n():
    config = dqn.DQNConfig(steps=400, eval_every=200, num_envs=2, buffer_size=200, batch_size=16,
                           learning_starts=20, eval_episodes=1, n_max=8)
    trainer = dqn.make_trainer(config, window=8)
    vs = stack_variants(_variants(config, [dict(target="nstep", n=1), dict(target="nstep", n=5)]))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    _, m = jax.jit(jax.vmap(trainer.train))(keys, vs)
    n_eff = np.asarray(m["mean_n_effective"])[:, -1]
    assert n_eff[0] == pytest.approx(1.0)
    # n = 5 clipped by episode ends (CartPole episodes are short early on) and the write head.
    assert 2.0 < n_eff[1] <= 5.0


def test_cartpole_learns_tiny(tmp_path):
    """Tiny version of the CartPole check: adaptive and n = 3, 2 seeds each, one program."""
    config = dqn.DQNConfig(env="CartPole-v1", seeds=2, steps=40_000, eval_every=10_000,
                           learning_starts=2_000, eval_episodes=4, out=str(tmp_path / "cp"),
                           progress=False)
    trainer = dqn.make_trainer(config, window=config.n_max)
    variants = [run_lib.Variant(label, p) for label, p in zip(
        ("adaptive", "n=3"),
        _variants(config, [dict(target="adaptive"), dict(target="nstep", n=3)]), strict=True)]
    summary = run_lib.run("dqn", config, dqn.make_trainer, variants=variants, window=config.n_max)
    del trainer
    rows = np.genfromtxt(tmp_path / "cp" / "metrics.csv", delimiter=",", names=True, dtype=None,
                         encoding=None)
    for label in ("adaptive", "n=3"):
        best = [max(r["eval_return"] for r in rows if r["variant"] == label and r["seed"] == s)
                for s in (0, 1)]
        # Random play scores ~20; a learning agent passes 100 within 40k steps here.
        assert np.mean(best) >= 100.0, (label, best)
    assert summary["status"] == "complete"
    assert jnp.isfinite(jnp.asarray(summary["final_return"])).all()


@pytest.mark.parametrize("channels", [1, 4, 10])
def test_matmul_conv_equals_lax_conv(channels):
    """The MinAtar net's two conv implementations: same parameter tree and initial values from
    the same key, and the same Q values (and gradients) on random boards, also under vmap over
    parameters (how seeds are batched)."""
    from anstep_jax.networks import QNetworkMinAtar

    nets = {impl: QNetworkMinAtar(num_actions=5, conv_impl=impl) for impl in ("xla", "matmul")}
    obs = jax.random.bernoulli(jax.random.PRNGKey(0), 0.3, (7, 10, 10, channels)).astype(jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    params = {k: jax.vmap(lambda key, n=n: n.init(key, obs[:1]))(keys) for k, n in nets.items()}
    assert jax.tree.structure(params["xla"]) == jax.tree.structure(params["matmul"])
    for a, b in zip(jax.tree.leaves(params["xla"]), jax.tree.leaves(params["matmul"]), strict=True):
        np.testing.assert_array_equal(a, b)
    p = params["xla"]
    q = {k: jax.vmap(n.apply, in_axes=(0, None))(p, obs) for k, n in nets.items()}
    np.testing.assert_allclose(q["matmul"], q["xla"], rtol=1e-5, atol=1e-5)
    grads = {k: jax.grad(lambda p, n=n: jnp.sum(jax.vmap(n.apply, in_axes=(0, None))(p, obs) ** 2))(p)
             for k, n in nets.items()}
    for a, b in zip(jax.tree.leaves(grads["xla"]), jax.tree.leaves(grads["matmul"]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("dtype", [jnp.bool_, jnp.uint8])
def test_narrow_patches_give_the_matmul_conv_exactly(dtype):
    """``matmul_narrow`` on boolean (MinAtar's replay) or uint8 planes: the same parameters as
    ``matmul``, and bit for bit the Q values and parameter gradients ``matmul`` gives on the same
    planes as f32, under vmap over parameters; float planes take the matmul path itself."""
    from anstep_jax.networks import QNetworkMinAtar

    nets = {impl: QNetworkMinAtar(num_actions=5, conv_impl=impl) for impl in ("matmul", "matmul_narrow")}
    raw = jax.random.randint(jax.random.PRNGKey(0), (7, 10, 10, 10), 0, 2 if dtype == jnp.bool_ else 256)
    planes = raw.astype(dtype)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    params = {k: jax.vmap(lambda key, n=n: n.init(key, planes[:1].astype(jnp.float32)))(keys)
              for k, n in nets.items()}
    for a, b in zip(jax.tree.leaves(params["matmul"]), jax.tree.leaves(params["matmul_narrow"]), strict=True):
        np.testing.assert_array_equal(a, b)
    p = params["matmul"]

    def loss(p, impl, obs):
        return jnp.sum(jax.vmap(nets[impl].apply, in_axes=(0, None))(p, obs) ** 2)

    wide = planes.astype(jnp.float32)
    np.testing.assert_array_equal(jax.jit(jax.vmap(nets["matmul_narrow"].apply, in_axes=(0, None)))(p, planes),
                                  jax.jit(jax.vmap(nets["matmul"].apply, in_axes=(0, None)))(p, wide))
    g_narrow = jax.jit(jax.grad(loss), static_argnums=1)(p, "matmul_narrow", planes)
    g_wide = jax.jit(jax.grad(loss), static_argnums=1)(p, "matmul", wide)
    for a, b in zip(jax.tree.leaves(g_narrow), jax.tree.leaves(g_wide), strict=True):
        np.testing.assert_array_equal(a, b)
    # The narrow patches really are uint8 in the program, and float input keeps the f32 path.
    hlo = jax.jit(nets["matmul_narrow"].apply).lower(jax.tree.map(lambda x: x[0], p), planes).as_text()
    assert "tensor<7x8x8x90xui8>" in hlo
    hlo_f = jax.jit(nets["matmul_narrow"].apply).lower(jax.tree.map(lambda x: x[0], p), wide).as_text()
    assert "ui8" not in hlo_f


def test_narrow_conv_trains_breakout_exactly_as_the_matmul_conv():
    """The whole DQN program on MinAtar (boolean replay, adaptive targets) with ``matmul_narrow``:
    the same parameters and metrics as ``matmul`` after training."""
    results = []
    for impl in ("matmul", "matmul_narrow"):
        cfg = dqn.DQNConfig(env="Breakout-MinAtar", conv_impl=impl, num_envs=2, buffer_size=400,
                            batch_size=8, learning_starts=40, steps=240, eval_every=120,
                            eval_episodes=1, target="adaptive", n_max=4, decay=0.25,
                            decay_unit="buffer", target_update_every=20)
        tr = dqn.make_trainer(cfg)
        state, m = jax.jit(tr.train)(jax.random.PRNGKey(2), tr.variant)
        results.append((state.params, m))
    for a, b in zip(jax.tree.leaves(results[0]), jax.tree.leaves(results[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_unknown_conv_impl_is_rejected_before_compiling():
    with pytest.raises(ConfigError, match="--conv-impl must be one of xla, matmul, matmul_narrow"):
        dqn.DQNConfig(env="Breakout-MinAtar", conv_impl="cudnn").validate()


def _count_conds(jaxpr) -> int:
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == "cond"
        for p in eqn.params.values():  # the jaxprs inside scans, conds, pjit, custom_vjp
            for j in (p if isinstance(p, (tuple, list)) else [p]):
                inner = getattr(j, "jaxpr", None)
                if inner is not None and hasattr(inner, "eqns"):
                    n += _count_conds(inner)
                elif hasattr(j, "eqns"):
                    n += _count_conds(j)
    return n


@pytest.mark.parametrize("target", ["nstep", "adaptive", "retrace"])
def test_learn_gate_select_equals_cond_and_has_no_branch(target):
    # learning_starts falls inside the first chunk, so both gates skip, then learn, in one chunk.
    base = dqn.DQNConfig(steps=240, eval_every=120, num_envs=2, buffer_size=64, batch_size=8,
                         learning_starts=50, target_update_every=20, eval_episodes=1, n_max=4,
                         n=3, target=target, trace_length=4)
    out, conds = {}, {}
    for gate in ("cond", "select"):
        trainer = dqn.make_trainer(dataclasses.replace(base, learn_gate=gate))
        keys = jax.random.split(jax.random.PRNGKey(3), 2)
        vs = stack_variants([trainer.variant, trainer.variant])
        out[gate] = jax.jit(jax.vmap(trainer.train))(keys, vs)
        state = trainer.init(keys[0], trainer.variant)
        conds[gate] = _count_conds(jax.make_jaxpr(trainer.run_chunk)(state, trainer.variant, 0).jaxpr)
    for a, b in zip(jax.tree.leaves(out["cond"]), jax.tree.leaves(out["select"]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(np.asarray(out["select"][1]["updates"])[0, -1]) > 0  # it did learn
    assert conds["select"] == conds["cond"] - 1


def test_unknown_learn_gate_is_rejected_before_compiling():
    with pytest.raises(ConfigError, match="--learn-gate must be one of auto, cond, select"):
        dqn.make_trainer(dqn.DQNConfig(learn_gate="maybe"))


def test_auto_learn_gate_is_cond_on_cpu_and_select_on_accelerators():
    assert dqn.resolve_learn_gate("auto", "cpu") == "cond"
    assert dqn.resolve_learn_gate("auto", "gpu") == "select"
    assert dqn.resolve_learn_gate("auto", "tpu") == "select"
    assert dqn.resolve_learn_gate("select", "cpu") == "select"
    assert dqn.resolve_learn_gate("cond", "gpu") == "cond"


def test_compact_replay_trains_identically():
    """``compact_replay`` on CartPole (frequent terminations: their bootstrap reads the next
    episode's first observation, multiplied by a zero discount) and Retrace's window reads: the
    same parameters and metrics as the stored layout, bit for bit, through a wrapped buffer."""
    for target in ("adaptive", "retrace"):
        results = []
        for compact in (False, True):
            config = dqn.DQNConfig(steps=400, eval_every=200, num_envs=2, buffer_size=64,
                                   batch_size=8, learning_starts=20, eval_episodes=1, n_max=4,
                                   trace_length=4, target=target, compact_replay=compact)
            tr = dqn.make_trainer(config)
            state, m = jax.jit(tr.train)(jax.random.PRNGKey(5), tr.variant)
            results.append(jax.tree.leaves((state.params, m)))
        for x, y in zip(*results, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_compact_replay_checkpoint_resumes_bit_exact(tmp_path):
    """A compact buffer's extra state (the final-observation ring, its indices, owners and
    counters, the head's next observations) survives an orbax checkpoint: a run resumed from its
    checkpoint 1 of 3 ends with the uninterrupted run's metrics and state. MountainCar's random
    policy truncates every 200 steps, so each lane's one-entry ring is written and reused."""
    import csv
    import json
    import shutil

    def go(out, resume=False):
        config = dqn.DQNConfig(env="MountainCar-v0", steps=1200, eval_every=400, num_envs=2,
                               buffer_size=64, batch_size=8, learning_starts=20, eval_episodes=1,
                               n_max=4, compact_replay=True, checkpoint_every=1, keep=5,
                               out=str(out), progress=False, resume=resume)
        return run_lib.run("dqn", config, dqn.make_trainer, log=lambda line: None)

    go(tmp_path / "ref")
    shutil.copytree(tmp_path / "ref", tmp_path / "cut")
    for step in (2, 3):
        shutil.rmtree(tmp_path / "cut" / "checkpoints" / str(step))
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    (tmp_path / "cut" / "summary.json").write_text(json.dumps(dict(summary, status="interrupted")))
    go(tmp_path / "cut", resume=True)
    ref_state, ref_step = run_lib.restore_checkpoint(tmp_path / "ref")
    cut_state, cut_step = run_lib.restore_checkpoint(tmp_path / "cut")
    assert ref_step == cut_step == 3
    assert np.asarray(ref_state["buffer"]["final_obs"]).shape[-2] == 1  # [rows, lanes, ceil(32 / 200), obs]
    assert np.all(np.asarray(ref_state["buffer"]["final_slot"]) >= 0)  # written
    assert np.all(np.asarray(ref_state["buffer"]["final_obs"]) != 0)
    for x, y in zip(jax.tree.leaves(ref_state), jax.tree.leaves(cut_state), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    def rows(run):
        with open(run / "metrics.csv") as f:
            return [{k: v for k, v in r.items() if k not in ("sps", "wall_s")}
                    for r in csv.DictReader(f)]

    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["status"] == "complete"
    assert rows(tmp_path / "ref") == rows(tmp_path / "cut")
    assert len(rows(tmp_path / "ref")) == 3
    # SAC's own columns stay empty for DQN
    assert all(r[k] == "" for r in rows(tmp_path / "ref") for k in ("alpha", "entropy", "actor_loss"))


@pytest.mark.parametrize("iters, every", [(12, 4), (10, 4), (3, 4), (8, 1)])
def test_scan_iterations_runs_between_before_every_kth_iteration(iters, every):
    """``between`` runs at the chunk's start and before every ``every``-th iteration of it (a
    shorter last block when ``every`` does not divide the chunk); the iterations and their
    metrics come in order, with the global index."""
    from flax import struct

    from anstep_jax.agents.common import scan_iterations

    @struct.dataclass
    class S:
        log: jax.Array  # per iteration: how many times ``between`` has run before it
        calls: jax.Array

    def iteration(s, variant, it):
        return s.replace(log=s.log.at[it % iters].set(s.calls)), it

    chunk = 2
    s, its = jax.jit(lambda s: scan_iterations(
        iteration, s, None, chunk, iters, every, lambda s: s.replace(calls=s.calls + 1)))(
            S(log=jnp.zeros(iters, jnp.int32), calls=jnp.int32(0)))
    np.testing.assert_array_equal(np.asarray(its), chunk * iters + np.arange(iters))
    np.testing.assert_array_equal(np.asarray(s.log), 1 + np.arange(iters) // every)


def _episode_starts(config):
    """Per lane, the replayed observations that begin an episode (after the lane's first)."""
    trainer = dqn.make_trainer(config)
    state, _ = jax.jit(trainer.train)(jax.random.PRNGKey(2), trainer.variant)
    data = jax.tree.map(np.asarray, state.buffer.data)
    ended = data["terminated"] | data["truncated"]  # [lanes, slots], in time order (no wrap)
    return [data["obs"][lane, 1:][ended[lane, :-1]] for lane in range(ended.shape[0])]


def test_reset_every_draws_fresh_starts_and_adds_no_conditional():
    """DQN with ``--reset-every 4`` on CartPole (random-policy episodes last longer than 4 steps):
    every episode in replay starts from its own fresh state, as with gymnax's auto-reset; with
    the refresh only at chunk starts (K larger than the chunk), a lane's episodes within a chunk
    reuse one start. The refresh is a block boundary of the scan, not a conditional."""
    base = dqn.DQNConfig(steps=600, eval_every=600, num_envs=2, buffer_size=600, batch_size=8,
                         learning_starts=1000, eval_episodes=1, epsilon_start=1.0, epsilon_end=1.0)
    for every, all_distinct in ((4, True), (1000, False)):
        starts = _episode_starts(dataclasses.replace(base, reset_every=every))
        for lane in starts:
            assert len(lane) >= 5
            assert (len({tuple(s) for s in lane}) == len(lane)) == all_distinct
    conds = {}
    for every in (0, 4):
        trainer = dqn.make_trainer(dataclasses.replace(base, reset_every=every))
        state = trainer.init(jax.random.PRNGKey(0), trainer.variant)
        conds[every] = _count_conds(jax.make_jaxpr(trainer.run_chunk)(state, trainer.variant, 0).jaxpr)
    assert conds[4] == conds[0]


def test_negative_reset_every_is_rejected_before_compiling():
    with pytest.raises(ConfigError, match="--reset-every must be >= 0, got -1"):
        dqn.make_trainer(dqn.DQNConfig(reset_every=-1))


# ------------------------------------------------------------------ the agent's targets, by hand
GAMMA, EPS, LAM, LANES, CAPACITY, WINDOW = 0.9, 0.2, 0.9, 2, 5, 4


def _linear_q(params, obs):
    return obs.astype(jnp.float32) @ params["w"] + params["b"]


_JITTED_TARGETS = {}


def _target_fn(target, double):
    """``dqn.make_target`` with a linear Q, compiled once per (target, double) in this module."""
    if (target, double) not in _JITTED_TARGETS:
        cfg = dqn.DQNConfig(target=target, gamma=GAMMA, double=double, target_epsilon=EPS,
                            retrace_lambda=LAM)
        _JITTED_TARGETS[target, double] = jax.jit(dqn.make_target(cfg, _linear_q, WINDOW))
    return _JITTED_TARGETS[target, double]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), target=st.sampled_from(["nstep", "adaptive", "retrace"]),
       double=st.booleans(), num_adds=st.integers(1, 3 * CAPACITY))
def test_targets_equal_a_plain_python_reference(seed, target, double, num_adds):
    """DQN's targets on a real replay (wrap-around, the write head, terminal and truncated steps
    inside windows, a truncation's final observation) against the per-sample definitions: Eq. 1
    with the bootstrap ``Q_target(s_n, argmax Q(s_n))`` (double) or ``max Q_target(s_n)``, n from
    Eq. 7 for adaptive; Retrace's backward recursion with ``c = lambda min(1, pi/mu)``."""
    rng = np.random.default_rng(seed)
    obs_dim, num_actions = 3, 3
    params = dict(w=rng.normal(size=(obs_dim, num_actions)).astype(np.float32),
                  b=rng.normal(size=num_actions).astype(np.float32))
    target_params = jax.tree.map(lambda x: (x + rng.normal(size=x.shape)).astype(np.float32), params)
    example = dict(obs=jnp.zeros(obs_dim), next_obs=jnp.zeros(obs_dim), action=jnp.int32(0),
                   reward=jnp.float32(0), terminated=jnp.bool_(False), truncated=jnp.bool_(False),
                   log_mu=jnp.float32(0))
    buf = buffer_lib.init(example, LANES, CAPACITY)
    history = []
    for t in range(num_adds):
        u = rng.uniform(size=LANES)
        terminated, truncated = u < 0.2, (u >= 0.2) & (u < 0.4)
        tr = dict(obs=rng.normal(size=(LANES, obs_dim)).astype(np.float32),
                  next_obs=rng.normal(size=(LANES, obs_dim)).astype(np.float32),
                  action=rng.integers(0, num_actions, LANES).astype(np.int32),
                  reward=rng.normal(size=LANES).astype(np.float32), terminated=terminated,
                  truncated=truncated,
                  log_mu=np.log(rng.uniform(0.1, 1.0, LANES)).astype(np.float32))
        history.append((tr, 3 * t))
        buf = buffer_lib.add(buf, tr, jnp.int32(3 * t))
    now, decay = 3 * num_adds + 1, 20.0
    n_max = {"nstep": 3, "adaptive": WINDOW, "retrace": WINDOW}[target]
    win = buffer_lib.sample(buf, jax.random.PRNGKey(seed % 1000), 64, WINDOW, jnp.int32(now),
                            n_max=n_max, decay=decay if target == "adaptive" else math.inf)
    g, trace_reach, evaluations = _target_fn(target, double)(params, target_params, buf, win)
    assert evaluations == (2 * WINDOW + 2 if target == "retrace" else 1)

    def q(p, o):
        return o @ p["w"] + p["b"]

    def pi(o):
        probs = np.full(num_actions, EPS / num_actions)
        probs[np.argmax(q(params, o))] += 1 - EPS
        return probs

    def v_retrace(o):
        return float(pi(o) @ q(target_params, o))

    def v_nstep(o):
        qt = q(target_params, o)
        return float(qt[np.argmax(q(params, o))] if double else qt.max())

    lanes, starts, ns = np.asarray(win.lane), np.asarray(win.slot[:, 0]), np.asarray(win.n)
    for b in range(64):
        lane = lanes[b]
        t0 = next(t for t in range(max(0, num_adds - CAPACITY), num_adds) if t % CAPACITY == starts[b])
        steps = []
        for t in range(t0, min(t0 + WINDOW, num_adds)):  # never past the write head
            steps.append(history[t][0])
            if steps[-1]["terminated"][lane] or steps[-1]["truncated"][lane]:
                break  # nor past an episode end
        if target == "adaptive":
            age = now - history[t0][1]
            if ref.near_half(ref.adaptive_n_float(age, n_max, decay)):
                continue  # float32 and float64 may round n differently there
            want_n = min(ref.adaptive_n(age, n_max, decay), len(steps))
        else:
            want_n = min(n_max, len(steps))
        assert ns[b] == want_n, (b, ns[b], want_n)
        steps = steps[:want_n]
        last = steps[-1]
        if target == "retrace":
            want = last["reward"][lane] + GAMMA * (1 - last["terminated"][lane]) * v_retrace(last["next_obs"][lane])
            traces = [0.0] * want_n
            for k in range(want_n - 2, -1, -1):
                o1, a1 = steps[k + 1]["obs"][lane], steps[k + 1]["action"][lane]
                c = traces[k + 1] = LAM * min(1.0, pi(o1)[a1] / math.exp(steps[k + 1]["log_mu"][lane]))
                want = steps[k]["reward"][lane] + GAMMA * (
                    v_retrace(o1) - c * q(target_params, o1)[a1] + c * want)
            np.testing.assert_allclose(float(trace_reach[b]), ref.retrace_reach(traces, want_n),
                                       rtol=1e-4)
        else:
            assert float(trace_reach[b]) == want_n
            want = sum(GAMMA**k * s["reward"][lane] for k, s in enumerate(steps))
            want += GAMMA**want_n * (1 - last["terminated"][lane]) * v_nstep(last["next_obs"][lane])
        np.testing.assert_allclose(float(g[b]), want, rtol=1e-4, atol=1e-4)
