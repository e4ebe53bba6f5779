"""SAC: targets against hand computations, one program for every n, and a small Pendulum check."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anstep_jax import buffer as buffer_lib
from anstep_jax import targets
from anstep_jax.agents import sac
from anstep_jax.agents.common import TargetParams
from anstep_jax.config import ConfigError

try:  # tests/ as a package, or tests/ on sys.path (pytest's default rootdir-less import)
    from tests import reference as ref
except ImportError:
    import reference as ref

GAMMA = 0.9


def tiny_config(**kw):
    base = dict(
        env="Pendulum-v1",
        num_envs=2,
        buffer_size=64,
        batch_size=8,
        hidden=16,
        updates_per_iter=1,
        learning_starts=0,
        steps=40,
        eval_every=20,
        eval_episodes=1,
        gamma=GAMMA,
        target="adaptive",
        n_max=4,
        decay=50.0,
        trace_length=4,
    )
    base.update(kw)
    return sac.SACConfig(**base)


# ------------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(env="CartPole-v1"), "discrete"),
        (dict(env="NoSuchEnv-v0"), "unknown env"),
        (dict(buffer_size=6, num_envs=2, n_max=4), "fewer than one window"),
        (dict(batch_size=128), "exceeds --buffer-size"),
        (dict(updates_per_iter=0), "updates-per-iter"),
        (dict(tau=0.0), "tau"),
        (dict(update_stream=1), "needs --overlap-updates"),
        (dict(target="retrace", soft_nstep=True), "soft-nstep is for the nstep and adaptive"),
        (dict(update_stream=-1, overlap_updates=True), "update-stream must be >= 0"),
        (dict(reset_every=4, store_env_state=True), "store-env-state needs gymnax's own auto-reset"),
    ],
)
def test_config_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        tiny_config(**kw).validate()


# ------------------------------------------------------------------------------- policy maths
def test_tanh_gaussian_log_prob_matches_sampler_and_uniform_density():
    key = jax.random.PRNGKey(0)
    mean = jax.random.normal(key, (64, 3)) * 0.5
    log_std = jnp.full((64, 3), -0.7)
    a, logp = sac.sample_tanh_gaussian(jax.random.PRNGKey(1), mean, log_std)
    np.testing.assert_allclose(
        sac.tanh_gaussian_log_prob(a, mean, log_std), logp, rtol=1e-4, atol=1e-4
    )
    # Density of tanh(N(0, 1)) in 1-d integrates to 1 over (-1, 1).
    xs = np.linspace(-0.99999, 0.99999, 20_001)
    dens = np.exp(
        np.asarray(
            sac.tanh_gaussian_log_prob(
                jnp.asarray(xs[:, None], jnp.float32), jnp.zeros((1, 1)), jnp.zeros((1, 1))
            )
        ),
        dtype=np.float64,
    )
    assert abs(np.trapezoid(dens, xs) - 1.0) < 1e-3
    assert sac.uniform_log_prob(3) == pytest.approx(-3 * math.log(2))


@pytest.mark.parametrize("log_std", [0.5, 1.0, 1.5, 2.0])
def test_behaviour_log_prob_gives_fresh_data_ratio_one(log_std):
    """The stored log mu is what Retrace's log pi recomputes from the stored action, so on data
    of age 0 every trace ratio pi / mu is 1, however wide the policy; the sampler's exact density
    is not (it drifts once tanh saturates in float32)."""
    mean = jax.random.normal(jax.random.PRNGKey(2), (4096, 6))
    log_std = jnp.full((4096, 6), log_std)
    action, log_mu = sac.sample_behaviour(jax.random.PRNGKey(3), mean, log_std)
    log_pi = sac.tanh_gaussian_log_prob(action, mean, log_std)
    traces = targets.retrace_coefficients(log_pi, log_mu, 1.0)
    np.testing.assert_array_equal(traces, 1.0)
    sampled, exact = sac.sample_tanh_gaussian(jax.random.PRNGKey(3), mean, log_std)
    np.testing.assert_array_equal(sampled, action)  # the same draw as the sampler's
    if float(log_std[0, 0]) >= 1.5:  # the sampler's density would cut fresh traces
        assert np.mean(np.asarray(targets.retrace_coefficients(log_pi, exact, 1.0)) < 0.9) > 0.2


def test_obs_norm_matches_numpy():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(3.0, 2.0, (5, 4)).astype(np.float32) for _ in range(7)]
    norm = sac.ObsNorm.create((4,))
    for c in chunks:
        norm = norm.update(jnp.asarray(c))
    allx = np.concatenate(chunks)
    np.testing.assert_allclose(norm.mean, allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(norm.var, allx.var(0), rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------------------- targets
def _tiny_buffer(obs_dim=3, act_dim=1, capacity=8):
    """One lane, 8 steps: a termination at slot 3, a truncation at slot 6, all slots written."""
    rng = np.random.default_rng(1)
    example = dict(
        obs=jnp.zeros(obs_dim),
        next_obs=jnp.zeros(obs_dim),
        action=jnp.zeros(act_dim),
        reward=jnp.float32(0),
        terminated=jnp.bool_(False),
        truncated=jnp.bool_(False),
        log_mu=jnp.float32(0),
    )
    buf = buffer_lib.init(example, 1, capacity)
    obs = rng.normal(size=(capacity + 1, obs_dim)).astype(np.float32)
    for t in range(capacity):
        buf = buffer_lib.add(
            buf,
            dict(
                obs=obs[None, t],
                next_obs=obs[None, t + 1],
                action=rng.uniform(-0.9, 0.9, (1, act_dim)),
                reward=np.float32([t + 1.0]),
                terminated=np.array([t == 3]),
                truncated=np.array([t == 6]),
                log_mu=np.float32([-1e9]),
            ),
            jnp.int32(0),
        )
    return buf


def _params(parts, key, obs_dim=3, act_dim=1):
    k1, k2 = jax.random.split(key)
    return sac.SACParams(
        actor=parts.actor_net.init(k1, jnp.zeros((1, obs_dim))),
        critic=parts.critic_net.init(k2, jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))),
        log_alpha=jnp.float32(0.0),
    )


@pytest.mark.parametrize("soft", [False, True])
def test_nstep_target_equals_hand_computation(soft):
    """Eq. 1 with the soft V(s_n); with ``soft_nstep`` also -alpha log mu at window steps k >= 1."""
    cfg = tiny_config(n_max=4, soft_nstep=soft)
    parts = sac.build(cfg)
    buf = _tiny_buffer()
    log_mu = np.random.default_rng(7).normal(-1.0, 0.5, buf.data["log_mu"].shape).astype(np.float32)
    buf = buf.replace(data=dict(buf.data, log_mu=jnp.asarray(log_mu)))
    params = _params(parts, jax.random.PRNGKey(2))
    target_critic = parts.critic_net.init(
        jax.random.PRNGKey(3), jnp.zeros((1, 3)), jnp.zeros((1, 1))
    )
    norm = sac.ObsNorm.create((3,)).update(jnp.asarray(buf.data["obs"][0]))
    win = buffer_lib.sample(buf, jax.random.PRNGKey(4), 32, 4, jnp.int32(0), n_max=4, decay=jnp.inf)
    alpha = 0.3
    key = jax.random.PRNGKey(5)
    got = jax.jit(parts.nstep_target)(key, params, target_critic, norm, buf, win, alpha)

    # Hand computation: V(s_n) from the raw networks, the tanh density written out directly.
    data = jax.tree.map(np.asarray, buf.data)
    slots = np.asarray(win.slot)
    n = np.asarray(win.n)
    boot = data["next_obs"][0][slots[np.arange(32), n - 1]]
    z = np.clip((boot - np.asarray(norm.mean)) / np.sqrt(np.asarray(norm.var) + 1e-8), -10, 10)
    mean, log_std = parts.actor_net.apply(params.actor, jnp.asarray(z))
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    a = jnp.tanh(u)
    logp = jnp.sum(
        jax.scipy.stats.norm.logpdf(u, mean, jnp.exp(log_std)) - jnp.log(1 - a**2 + 1e-12), -1
    )
    q = jnp.min(parts.critic_net.apply(target_critic, jnp.asarray(z), a), -1)
    v = np.asarray(q - alpha * logp)
    expected = []
    for b in range(32):
        g, disc = 0.0, 1.0
        for k in range(n[b]):
            s = slots[b, k]
            bonus = -alpha * data["log_mu"][0, s] if (soft and k > 0) else 0.0
            g += disc * (data["reward"][0, s] + bonus)
            disc *= GAMMA * (1.0 - data["terminated"][0, s])
        expected.append(g + disc * v[b])
        # The window stops at the episode end: termination at slot 3, truncation at slot 6.
        first = slots[b, 0]
        ends = [e for e in (3, 6, 7) if e >= first]
        assert n[b] == min(4, ends[0] - first + 1)
    np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-4, atol=1e-4)


def _action_blind(critic_params, obs_dim):
    """Zero the action rows of each critic's first layer: Q(s, a) = f(s)."""

    def zero(path, x):
        names = [getattr(p, "key", "") for p in path]
        if "Dense_0" in names and names[-1] == "kernel":
            return x.at[obs_dim:].set(0.0)
        return x

    return jax.tree_util.tree_map_with_path(zero, critic_params)


@pytest.mark.parametrize("lam", [1.0, 0.0])
def test_retrace_reduces_to_nstep_and_one_step(lam):
    """With an action-blind critic (Q(s, a) = V(s)) and alpha = 0: Retrace with pi <= mu
    (c = lambda = 1) is exactly the n-step return with the same n; with lambda = 0 it is the
    one-step return r_0 + gamma (1 - term_0) V(s_1)."""
    cfg = tiny_config(target="retrace", trace_length=4, retrace_lambda=lam)
    parts = sac.build(cfg)
    buf = _tiny_buffer()
    params = _params(parts, jax.random.PRNGKey(2))
    target_critic = _action_blind(params.critic, 3)
    norm = sac.ObsNorm.create((3,))
    win = buffer_lib.sample(buf, jax.random.PRNGKey(4), 32, 4, jnp.int32(0), n_max=4, decay=jnp.inf)
    got = jax.jit(parts.retrace_target)(jax.random.PRNGKey(6), params, target_critic, norm, buf, win, 0.0)
    if lam == 1.0:
        want = jax.jit(parts.nstep_target)(jax.random.PRNGKey(7), params, target_critic, norm, buf, win, 0.0)
    else:
        win1 = win.replace(n=jnp.ones_like(win.n))
        want = jax.jit(parts.nstep_target)(
            jax.random.PRNGKey(7), params, target_critic, norm, buf, win1, 0.0
        )
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-4)


# ------------------------------------------------------------------------------- one program
def test_variants_share_one_program():
    cfg = tiny_config(target="adaptive", n_max=4)
    trainer = sac.make_trainer(cfg)
    init = jax.jit(trainer.init)
    run_chunk = jax.jit(trainer.run_chunk)
    one_step = TargetParams(n_max=jnp.int32(1), decay=jnp.float32(jnp.inf))
    adaptive = trainer.variant
    results = {}
    for name, v in (("n1", one_step), ("adaptive", adaptive)):
        state = init(jax.random.PRNGKey(0), v)
        state, m = run_chunk(state, v, 0)
        state, m = run_chunk(state, v, 1)
        results[name] = jax.tree.map(np.asarray, m)
        assert bool(m["finite"]), name
    assert run_chunk._cache_size() == 1
    assert results["n1"]["mean_n_effective"] == pytest.approx(1.0)
    assert results["adaptive"]["mean_n_effective"] > 1.0
    assert int(results["n1"]["updates"]) == 40 // 2  # one update per iteration


# ------------------------------------------------------------------------------- learning
def test_pendulum_learns():
    """Small and fast version of the issue's bar (>= -200 within 20k steps, see
    experiments/sac_pendulum.py): 2 seeds, 64-unit networks, 6k steps on 4 envs with UTD 1."""
    cfg = sac.SACConfig(
        env="Pendulum-v1",
        num_envs=4,
        updates_per_iter=4,
        batch_size=128,
        hidden=64,
        lr=1e-3,
        buffer_size=6000,
        learning_starts=1000,
        steps=6000,
        eval_every=6000,
        eval_episodes=8,
        target="nstep",
        n=1,
    )
    trainer = sac.make_trainer(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    _, m = jax.jit(jax.vmap(trainer.train))(keys)
    final = np.asarray(m["eval_return"])[:, -1]
    assert np.all(np.asarray(m["finite"]))
    assert final.mean() >= -400.0, final  # random policy: about -1200 .. -1500


# ------------------------------------------------------------------------------- lockstep eval
def test_lockstep_eval_needs_a_whole_episode_per_chunk():
    with pytest.raises(ConfigError, match="eval-lockstep needs --eval-every"):
        tiny_config(eval_lockstep=True, eval_every=398, steps=800).validate()  # 2 envs x 200 steps
    with pytest.raises(ConfigError, match="got chunks of 40 env steps"):  # a run of one short chunk
        tiny_config(eval_lockstep=True, eval_every=400, steps=40).validate()
    tiny_config(eval_lockstep=True, eval_every=400, steps=800).validate()


def test_lockstep_eval_equals_sequential_eval_of_the_chunk_start_policy():
    """Chunk 0's lockstep evaluation (eval envs stepped with the training envs, while training
    changes the live policy) returns what a separate sequential evaluation of the chunk's starting
    policy returns; the last chunk evaluates the final policy (its env steps, its return)."""
    cfg = tiny_config(eval_lockstep=True, eval_every=400, steps=800, eval_episodes=3,
                      learning_starts=100, buffer_size=512)
    learner = sac.make_learner(cfg)
    trainer, parts = learner.trainer, learner.parts
    env = parts.env
    state0 = jax.jit(trainer.init)(jax.random.PRNGKey(3), trainer.variant)
    run_chunk = jax.jit(trainer.run_chunk)
    state1, m0 = run_chunk(state0, trainer.variant, 0)
    state2, m1 = run_chunk(state1, trainer.variant, 1)
    assert run_chunk._cache_size() == 1  # the chunk index is data, the last chunk too

    def sequential(state, key):
        def pol(k, obs):
            mean, _ = parts.policy(state.params.actor, state.obs_norm, obs)
            return parts.to_env_action(jnp.tanh(mean))
        return float(sac.evaluate(env, pol, key, 3, env.max_episode_steps))

    _, k_lock = jax.random.split(state0.key)
    want0 = sequential(state0, k_lock)
    assert float(m0["eval_return"]) == pytest.approx(want0, rel=1e-5, abs=1e-3)
    assert int(m0["eval_env_steps"]) == 0 and int(m0["env_steps"]) == 400
    # The policy changed during chunk 0, so evaluating the end policy gives another number.
    assert abs(sequential(state1, k_lock) - want0) > 1e-3
    assert int(m1["eval_env_steps"]) == int(m1["env_steps"]) == 800
    assert int(state2.update_count) == 800 // 2 - 100 // 2


# ------------------------------------------------------------------------------- fused update
def test_twin_q_ensemble_equals_separate_mlps():
    """The ensemble critic has the parameters (tree and values) of two separate MLPs and their
    outputs, for any leading shape."""
    from anstep_jax import networks

    net = networks.TwinQNetwork(hidden=(16, 16))
    for lead in [(5,), (3, 4), ()]:
        obs, act = jnp.ones(lead + (3,)) * 0.3, jnp.ones(lead + (2,)) * -0.2
        params = net.init(jax.random.PRNGKey(0), obs, act)
        mlp = networks.MLP(hidden=(16, 16), out=1)
        x = jnp.concatenate([obs, act], axis=-1)
        for i in range(2):
            sub = {"params": params["params"][f"q{i}"]}
            ref = mlp.init(jax.random.fold_in(jax.random.PRNGKey(0), i), x)
            assert jax.tree.structure(sub) == jax.tree.structure(ref)
            np.testing.assert_allclose(net.apply(params, obs, act)[..., i], mlp.apply(sub, x)[..., 0],
                                       rtol=1e-5, atol=1e-6)


def test_learn_equals_scan_of_keyed_updates():
    """``learn`` (random numbers drawn before the loop) makes the same updates as a scan of
    ``update`` over the split keys, as ``common.learn_if`` ran them."""
    cfg = tiny_config(updates_per_iter=3, learning_starts=0)
    learner = sac.make_learner(cfg)
    tr = learner.trainer
    state = jax.jit(tr.init)(jax.random.PRNGKey(0), tr.variant)
    state, _ = jax.jit(tr.run_chunk)(state, tr.variant, 0)  # some data and some learning
    key = jax.random.PRNGKey(9)

    def by_keys(s):
        s, m = jax.lax.scan(lambda s, k: learner.update(s, tr.variant, k), s, jax.random.split(key, 3))
        return s, jax.tree.map(jnp.mean, m)

    s1, m1 = jax.jit(by_keys)(state)
    s2, m2 = jax.jit(lambda s: learner.learn(s, tr.variant, key))(state)
    for a, b in zip(jax.tree.leaves((s1, m1)), jax.tree.leaves((s2, m2)), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)


def test_flat_optimizer_makes_the_same_updates():
    """``flat_optimizer`` (optax.flatten: each network's Adam on one concatenated vector) makes the
    updates of the per-matrix optimizers over a chunk of data and 20 updates, up to float rounding:
    Adam is elementwise, and the gradient clip's global norm (on here) is the same sum over every
    entry; only the optimizer state's layout differs."""
    results = []
    for flat in (False, True):
        tr = sac.make_trainer(tiny_config(updates_per_iter=2, flat_optimizer=flat, max_grad_norm=0.5))
        state = jax.jit(tr.init)(jax.random.PRNGKey(0), tr.variant)
        init_params = state.params
        state, m = jax.jit(tr.run_chunk)(state, tr.variant, 0)
        results.append((state, m))
    (a, ma), (b, mb) = results
    assert int(a.update_count) == 20 and int(b.update_count) == 20
    # equal up to float rounding (the flattened update sums and fuses in another order): the
    # parameters to 1e-6, the evaluation return of a 200-step episode to 1e-5 of its size
    for x, y in zip(jax.tree.leaves((a.params, a.target_critic, ma)),
                    jax.tree.leaves((b.params, b.target_critic, mb)), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    assert len(jax.tree.leaves(b.critic_opt)) < len(jax.tree.leaves(a.critic_opt))
    # and the updates moved the parameters (the comparison is not between two initial states)
    moved = [float(jnp.max(jnp.abs(x - y))) for x, y in
             zip(jax.tree.leaves(a.params), jax.tree.leaves(init_params), strict=True)]
    assert max(moved) > 1e-3


# ------------------------------------------------------------------------------- overlapped updates
def _close(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)


def test_overlapped_iteration_learns_from_the_replay_up_to_the_previous_step():
    """``overlap_updates``: acting and the env step are the ordinary iteration's; the updates add
    the previous iteration's transition (``pending``) and then make what ``learn`` makes of that
    replay; this step's transition becomes the next ``pending``."""
    cfg = tiny_config(updates_per_iter=2, overlap_updates=True)
    over, plain = sac.make_learner(cfg), sac.make_learner(tiny_config(updates_per_iter=2))
    tr = over.trainer
    state = jax.jit(tr.init)(jax.random.PRNGKey(1), tr.variant)
    state, _ = jax.jit(tr.run_chunk)(state, tr.variant, 0)  # some data and some learning
    assert bool(state.pending["valid"])
    it = jnp.int32(tr.steps_per_chunk // cfg.num_envs)  # the next iteration
    s_over, m_over = jax.jit(over.iteration)(state, tr.variant, it)
    s_plain, _ = jax.jit(plain.iteration)(state, tr.variant, it)
    p = state.pending
    pre = state.replace(buffer=buffer_lib.add(state.buffer, p["transition"], p["stamp"]))
    k_upd = jax.random.split(state.key, 4)[3]
    s_learn, m_learn = jax.jit(lambda s: plain.learn(s, tr.variant, k_upd))(pre)

    acting = ("env_state", "obs", "obs_norm", "env_steps", "episode_return", "key")
    _close([getattr(s_over, f) for f in acting], [getattr(s_plain, f) for f in acting])
    _close(s_over.buffer, pre.buffer)
    _close([getattr(s_over, f) for f in sac.LEARNER_FIELDS], [getattr(s_learn, f) for f in sac.LEARNER_FIELDS])
    _close([m_over[k] for k in sac.UPDATE_METRICS], [m_learn[k] for k in sac.UPDATE_METRICS])
    # This step's transition waits as the next pending one: what the ordinary iteration wrote.
    head = int(state.buffer.pos)
    _close(s_over.pending["transition"], jax.tree.map(lambda d: d[:, head], s_plain.buffer.data))
    assert int(s_over.pending["stamp"]) == int(state.update_count)
    # The ordinary iteration learns from a replay one step newer: other parameters.
    assert not all(np.allclose(np.asarray(x), np.asarray(y)) for x, y in
                   zip(jax.tree.leaves(s_over.params), jax.tree.leaves(s_plain.params), strict=True))

    def on_stream(learner):
        eqns = jax.make_jaxpr(learner.iteration)(state, tr.variant, it).jaxpr.eqns
        return [e for e in eqns if e.primitive.name == "compute_on"
                and e.params["compute_type"] == sac.UPDATE_STREAM]

    # The stream annotation is opt-in (--update-stream N; it aborted XLA's GPU compiler on jax
    # 0.11.2): with it the updates are one compute_on computation whose outputs are the learner,
    # the replay and the metrics; without it, and in the ordinary iteration, there is none.
    streamed = sac.make_learner(tiny_config(updates_per_iter=2, overlap_updates=True,
                                            update_stream=1))
    calls = on_stream(streamed)
    outs = jax.tree.leaves(({f: getattr(state, f) for f in sac.LEARNER_FIELDS}, state.buffer))
    assert len(calls) == 1 and len(calls[0].outvars) == len(outs) + len(sac.UPDATE_METRICS)
    assert on_stream(over) == [] and on_stream(plain) == []


def test_overlapped_first_iteration_adds_and_learns_nothing():
    """With no previous transition (the first iteration, even with learning_starts = 0), the
    updates change nothing and the replay stays empty; the step's transition becomes pending."""
    over = sac.make_learner(tiny_config(updates_per_iter=2, overlap_updates=True, learning_starts=0))
    tr = over.trainer
    state = jax.jit(tr.init)(jax.random.PRNGKey(2), tr.variant)
    s1, m1 = jax.jit(over.iteration)(state, tr.variant, jnp.int32(0))
    assert int(s1.buffer.size) == 0 and int(s1.buffer.pos) == 0
    assert int(s1.update_count) == 0 and float(m1["learning"]) == 0.0
    _close(s1.params, state.params)
    assert bool(s1.pending["valid"])
    s2, m2 = jax.jit(over.iteration)(s1, tr.variant, jnp.int32(1))
    assert int(s2.buffer.size) == 1 and int(s2.update_count) == 2 and float(m2["learning"]) == 1.0


def test_overlapped_chunk_copies_no_replay_storage_and_keeps_the_annotation():
    """The compiled chunk (donated, CPU) has no copy of a replay array: the replay is written and
    read inside the updates' computation, in place. The stream annotation survives vmap over seeds
    and the chunk's scan into the lowered program. (The CPU is a proxy: a GPU build may differ.)"""
    import re

    cfg = tiny_config(updates_per_iter=2, overlap_updates=True, update_stream=1, buffer_size=256)
    tr = sac.make_trainer(cfg)
    state = jax.jit(tr.init)(jax.random.PRNGKey(0), tr.variant)
    text = jax.jit(tr.run_chunk, donate_argnums=0).lower(state, tr.variant, 0).compile().as_text()
    lanes, per_lane = cfg.num_envs, cfg.buffer_size // cfg.num_envs
    storage = re.compile(rf"= \S*\[{lanes},{per_lane}[\],]")
    lines = [ln for ln in text.split("\n") if storage.search(ln)]
    assert lines  # the pattern does find the replay's arrays
    assert [ln for ln in lines if re.search(r" copy(-start)?\(", ln)] == []
    seeds = jax.vmap(lambda k: tr.init(k, tr.variant))(jax.random.split(jax.random.PRNGKey(0), 2))
    lowered = jax.jit(jax.vmap(tr.run_chunk, in_axes=(0, None, None))).lower(seeds, tr.variant, 0)
    assert '_xla_stream_annotation = "1"' in lowered.as_text()


# ------------------------------------------------------------------------------- compact replay
@pytest.mark.parametrize("target, overlap", [("retrace", False), ("adaptive", True)])
def test_compact_replay_trains_identically(target, overlap):
    """``compact_replay`` (no per-step next_obs in replay) trains exactly as the stored layout:
    1,200 steps on 2 Pendulum lanes cross three 200-step time limits per lane (truncations that
    bootstrap from the ring's final observations) and wrap a 128-slot lane buffer three times,
    whose one-entry ring each truncation reuses; also with ``overlap_updates``, whose adds are
    delayed a step and skipped (advance=False) at the first."""
    kw = dict(target=target, steps=1200, eval_every=400, buffer_size=256, learning_starts=100,
              overlap_updates=overlap)
    results = []
    for compact in (False, True):
        tr = sac.make_trainer(tiny_config(compact_replay=compact, **kw))
        state, m = jax.jit(tr.train)(jax.random.PRNGKey(3), tr.variant)
        assert state.buffer.compact == compact
        if compact:
            assert state.buffer.final_obs.shape[1] == 1 and np.all(state.buffer.final_slot >= 0)
        results.append((state.params, m))
    (p_stored, m_stored), (p_compact, m_compact) = results
    for x, y in zip(jax.tree.leaves((p_stored, m_stored)), jax.tree.leaves((p_compact, m_compact)),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_metrics_csv_keeps_the_temperature_entropy_and_actor_loss(tmp_path):
    """A SAC run's metrics.csv has ``alpha`` (the temperature at the chunk's end, positive and
    moving under autotuning), ``entropy`` and ``actor_loss`` filled in on chunks that learned."""
    import csv

    from anstep_jax import run as run_lib

    cfg = tiny_config(steps=80, eval_every=20, learning_starts=20, updates_per_iter=2,
                      out=str(tmp_path / "run"), progress=False, checkpoint_every=0)
    run_lib.run("sac", cfg, sac.make_trainer)
    with (tmp_path / "run" / "metrics.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    alphas = [float(r["alpha"]) for r in rows]
    assert all(a > 0 for a in alphas) and len(set(alphas)) == 4  # the temperature is tuned
    learned = [r for r in rows if int(r["updates"]) > 0]
    assert learned and all(np.isfinite(float(r["entropy"])) and np.isfinite(float(r["actor_loss"]))
                           for r in learned)


@pytest.mark.parametrize("target", ["adaptive", "retrace"])
def test_replay_sized_to_the_budget_trains_as_a_larger_one(target):
    """A replay that the run never fills trains exactly as a larger one: sampling draws over the
    slots written, never over capacity, so ``experiments/configs/sac_humanoid_256k.yaml`` (a
    262,144-transition replay for 256k steps) gives what the 1M-transition files give over their
    first 256k steps. 400 steps on 2 lanes write 200 slots per lane; 208 and 512 slots per lane
    against each other (a 200-step time limit inside, truncation included)."""
    kw = dict(target=target, steps=400, eval_every=200, learning_starts=50, updates_per_iter=2)
    results = []
    for per_lane in (208, 512):
        tr = sac.make_trainer(tiny_config(buffer_size=2 * per_lane, **kw))
        state, m = jax.jit(tr.train)(jax.random.PRNGKey(5), tr.variant)
        assert state.buffer.capacity == per_lane and int(state.buffer.size) == 200
        results.append((state.params, m))
    (p_small, m_small), (p_large, m_large) = results
    for x, y in zip(jax.tree.leaves((p_small, m_small)), jax.tree.leaves((p_large, m_large)),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_pooled_resets_on_pendulum_train_and_add_no_conditional():
    """``--reset-every`` on a gymnax env (Pendulum): the run trains to finite metrics, and the
    refresh is a boundary between scan blocks, so the chunk has no more conditionals than with
    gymnax's own auto-reset."""
    from test_dqn import _count_conds

    conds = {}
    for every in (0, 5):
        trainer = sac.make_trainer(tiny_config(reset_every=every))
        state = trainer.init(jax.random.PRNGKey(0), trainer.variant)
        conds[every] = _count_conds(jax.make_jaxpr(trainer.run_chunk)(state, trainer.variant, 0).jaxpr)
        if every:
            _, m = jax.jit(trainer.train)(jax.random.PRNGKey(1), trainer.variant)
            assert np.isfinite(np.asarray(m["eval_return"])).all()
    assert conds[5] == conds[0]


@pytest.mark.parametrize("compact", [False, True])
def test_retrace_equals_its_backward_recursion_with_fractional_traces(compact):
    """SAC Retrace on a wrapped replay (terminal and truncated steps inside windows, windows cut
    by the write head) with traces strictly between 0 and lambda, against the recursion
    ``G_k = r_k + gamma (1 - term_k) [V(s_{k+1}) - c_{k+1} Q(s_{k+1}, a_{k+1}) + c_{k+1} G_{k+1}]``,
    ``c = lambda min(1, pi/mu)``, ``V`` the soft value, ``G_{n-1}`` bootstrapping from the stored
    next (after a truncation: final) observation."""
    alpha, lam, lanes, capacity, num_adds, batch = 0.3, 0.8, 2, 7, 12, 64
    rng = np.random.default_rng(0)
    cfg = tiny_config(target="retrace", trace_length=4, retrace_lambda=lam, compact_replay=compact)
    parts = sac.build(cfg)
    params = _params(parts, jax.random.PRNGKey(2))
    target_critic = parts.critic_net.init(jax.random.PRNGKey(3), jnp.zeros((1, 3)), jnp.zeros((1, 1)))
    norm = sac.ObsNorm.create((3,))
    example = dict(obs=jnp.zeros(3), next_obs=jnp.zeros(3), action=jnp.zeros(1), reward=jnp.float32(0),
                   terminated=jnp.bool_(False), truncated=jnp.bool_(False), log_mu=jnp.float32(0))
    buf = buffer_lib.init(example, lanes, capacity, compact, time_limit=3 if compact else None)
    obs = rng.normal(size=(num_adds + 1, lanes, 3)).astype(np.float32)
    final = rng.normal(size=(num_adds, lanes, 3)).astype(np.float32)
    terminated, truncated = np.zeros((num_adds, lanes), bool), np.zeros((num_adds, lanes), bool)
    terminated[6, 0], truncated[9, 0], truncated[8, 1], terminated[11, 1] = True, True, True, True
    history = []
    for t in range(num_adds):
        tr = dict(obs=obs[t], next_obs=np.where(truncated[t][:, None], final[t], obs[t + 1]),
                  action=rng.uniform(-0.95, 0.95, (lanes, 1)).astype(np.float32),
                  reward=rng.normal(size=lanes).astype(np.float32), terminated=terminated[t],
                  truncated=truncated[t], log_mu=rng.normal(0.0, 1.0, lanes).astype(np.float32))
        history.append(tr)
        buf = buffer_lib.add(buf, tr, jnp.int32(t))
    win = buffer_lib.sample(buf, jax.random.PRNGKey(5), batch, 4, jnp.int32(num_adds), n_max=4, decay=jnp.inf)
    eps_w = jax.random.normal(jax.random.PRNGKey(7), (batch, 4, 1))
    eps_b = jax.random.normal(jax.random.PRNGKey(8), (batch, 1))
    got, got_reach = map(np.asarray, jax.jit(parts.target_from_noise)(
        (eps_w, eps_b), params, target_critic, norm, buf, win, alpha))

    def policy(o):
        return parts.policy(params.actor, norm, jnp.asarray(o)[None])

    def soft_v(o, eps):
        mean, log_std = policy(o)
        a, log_p = sac.tanh_gaussian_from_noise(jnp.asarray(eps)[None], mean, log_std)
        return float((jnp.min(parts.q_values(target_critic, norm, jnp.asarray(o)[None], a), -1) - alpha * log_p)[0])

    def q(o, a):
        return float(jnp.min(parts.q_values(target_critic, norm, jnp.asarray(o)[None], jnp.asarray(a)[None]), -1)[0])

    def log_pi(o, a):
        return float(sac.tanh_gaussian_log_prob(jnp.asarray(a)[None], *policy(o))[0])

    lane_of, starts, ns = np.asarray(win.lane), np.asarray(win.slot[:, 0]), np.asarray(win.n)
    fractional = 0
    for b in range(batch):
        lane = lane_of[b]
        t0 = next(t for t in range(num_adds - capacity, num_adds) if t % capacity == starts[b])
        steps = []
        for t in range(t0, min(t0 + 4, num_adds)):
            steps.append(history[t])
            if terminated[t, lane] or truncated[t, lane]:
                break
        assert ns[b] == len(steps)
        last = steps[-1]
        want = last["reward"][lane] + GAMMA * (1 - last["terminated"][lane]) * soft_v(last["next_obs"][lane], eps_b[b])
        traces = [0.0] * len(steps)
        for k in range(len(steps) - 2, -1, -1):
            o1, a1 = steps[k + 1]["obs"][lane], steps[k + 1]["action"][lane]
            c = traces[k + 1] = lam * min(1.0, math.exp(log_pi(o1, a1) - steps[k + 1]["log_mu"][lane]))
            fractional += 0 < c < lam
            want = steps[k]["reward"][lane] + GAMMA * (soft_v(o1, eps_w[b, k + 1]) - c * q(o1, a1) + c * want)
        np.testing.assert_allclose(got[b], want, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(got_reach[b], ref.retrace_reach(traces, len(steps)), rtol=1e-4)
    assert fractional > 10  # the traces were cut, not all 0 or lambda
