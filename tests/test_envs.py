"""gymnax adapter: Asterix's loop-free free-slot search equals gymnax's while loop, and Seaquest's
scatter-free entity buffers equal gymnax's helpers."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anstep_jax import envs

ENTITIES = st.lists(st.integers(0, 1), min_size=8, max_size=8)
_OURS = jax.jit(envs.asterix_free_slot)


def _gymnax_loop():
    from gymnax.environments.minatar import asterix

    return jax.jit(asterix.while_sample_slots)  # the function object gymnax ships, loop and all


GYMNAX_LOOP = _gymnax_loop()


@settings(max_examples=200, deadline=None)
@given(entities=ENTITIES, seed=st.integers(0, 2**31 - 1))
def test_asterix_free_slot_equals_gymnax_loop(entities, seed):
    key = jax.random.PRNGKey(seed)
    e = jnp.asarray(entities, jnp.int32)
    want = GYMNAX_LOOP(key, e)
    got = _OURS(key, e)
    assert [int(x) for x in got] == [int(x) for x in want], (entities, want, got)


def test_asterix_free_slot_edges():
    key = jax.random.PRNGKey(3)
    order = np.asarray(jax.random.permutation(key, jnp.arange(8)))
    full = jnp.ones(8, jnp.int32)
    assert [int(x) for x in envs.asterix_free_slot(key, full)] == [order[7], 0]  # none free
    only_first = full.at[order[0]].set(0)  # free only at permuted position 0: never checked
    assert [int(x) for x in envs.asterix_free_slot(key, only_first)] == [order[7], 0]
    only_last = full.at[order[7]].set(0)
    assert [int(x) for x in envs.asterix_free_slot(key, only_last)] == [order[7], 1]


def _adapter_and_gymnax(name):
    """``(env, raw, params, ours, theirs)``: our adapter and gymnax's own env for ``name``, with
    one-step functions ``(key, state, action) -> (state, (obs, reward, episode ended))`` each."""
    import gymnax

    raw, params = gymnax.make(name)
    env = envs.make_env(name)

    def ours(k, s, a):
        s, o = env.step(k, s, a)
        return s, (o.obs, o.reward, o.terminated | o.truncated)

    def theirs(k, s, a):
        obs, s, r, term, trunc, _ = raw.step(k, s, a, params)
        return s, (obs, r, term | trunc)

    return env, raw, params, ours, theirs


def test_asterix_adapter_matches_gymnax_step_for_step():
    """300 random steps through our adapter and through gymnax's own step: identical."""
    env, raw, params, ours, theirs = _adapter_and_gymnax("Asterix-MinAtar")

    def roll(step_fn, key):
        obs, state = raw.reset(key, params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (), 0, env.num_actions)
            state, out = step_fn(ks, state, a)
            return state, (out[0], out[1], out[2])

        _, traj = jax.lax.scan(body, state, jax.random.split(key, 300))
        return traj

    for seed in (0, 1):
        a = jax.jit(lambda k: roll(ours, k))(jax.random.PRNGKey(seed))
        b = jax.jit(lambda k: roll(theirs, k))(jax.random.PRNGKey(seed))
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert float(jnp.sum(a[2])) >= 1  # at least one episode ended: resets were exercised


# ------------------------------------------------------------------ Seaquest without scatters
def _seaquest_helpers():
    from gymnax.environments.minatar import seaquest_helpers

    return seaquest_helpers


_SQ = _seaquest_helpers()
_SQ_SIZE = _SQ.MAX_ENTITIES  # 100 rows per entity buffer in gymnax 1.0
# gymnax's own functions, captured before any patch (the patch swaps module attributes)
_THEIRS = dict(compact=jax.jit(_SQ.compact), append_many=jax.jit(_SQ.append_many),
               draw=jax.jit(_SQ.draw_entities, static_argnums=(3, 4)))
_MINE = dict(compact=jax.jit(envs.seaquest_compact), append_many=jax.jit(envs.seaquest_append_many),
             draw=jax.jit(envs.seaquest_draw_entities, static_argnums=(3, 4)))


def _entities(seed, width):
    return jax.random.randint(jax.random.PRNGKey(seed), (_SQ_SIZE, width), -1, 11)


def _mask(seed, p):
    """A keep/enabled mask: p = 0 none, p = 1 all, else Bernoulli(p)."""
    return jax.random.bernoulli(jax.random.PRNGKey(seed + 7), p, (_SQ_SIZE,))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**30), p=st.sampled_from([0.0, 0.05, 0.5, 0.95, 1.0]),
       width=st.sampled_from([3, 4, 5]))
def test_seaquest_compact_equals_gymnax(seed, p, width):
    ent, keep = _entities(seed, width), _mask(seed, p)
    for x, y in zip(_MINE["compact"](ent, keep), _THEIRS["compact"](ent, keep), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert x.dtype == y.dtype


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**30), p=st.sampled_from([0.0, 0.1, 0.5, 1.0]),
       count=st.sampled_from([0, 1, 37, 95, 99, 100]))
def test_seaquest_append_many_equals_gymnax(seed, p, count):
    """Rows at and past ``count`` are random too (gymnax adds rather than sets; both must agree),
    and a nearly full buffer drops what does not fit (count 95-100)."""
    ent, new, enabled = _entities(seed, 3), _entities(seed + 1, 3), _mask(seed, p)
    c = jnp.int32(count)
    for x, y in zip(_MINE["append_many"](ent, c, new, enabled), _THEIRS["append_many"](ent, c, new, enabled),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**30), count=st.sampled_from([0, 1, 5, 60, 100]), trail=st.booleans(),
       channel=st.sampled_from([2, 5, 9]))
def test_seaquest_draw_entities_equals_gymnax(seed, count, trail, channel):
    """Entities off the board, several on one cell, and a board that already holds 1s."""
    ent = _entities(seed, 4)
    obs = jax.random.bernoulli(jax.random.PRNGKey(seed + 3), 0.2, (10, 10, 10)).astype(jnp.float32)
    c = jnp.int32(count)
    np.testing.assert_array_equal(np.asarray(_MINE["draw"](obs, ent, c, channel, trail)),
                                  np.asarray(_THEIRS["draw"](obs, ent, c, channel, trail)))


def test_seaquest_without_scatter_matches_gymnax_step_for_step(monkeypatch):
    """400 random steps of 4 envs through our adapter with ``SEAQUEST_GATHER`` on and through
    gymnax's own step: identical observations, rewards, ends and entity buffers."""
    monkeypatch.setattr(envs, "SEAQUEST_GATHER", True)
    env, raw, params, ours, theirs = _adapter_and_gymnax("Seaquest-MinAtar")

    def roll(step_fn, key):
        keys = jax.random.split(key, 4)
        _, state = jax.vmap(lambda k: raw.reset(k, params))(keys)

        def body(state, k):
            ka, ks = jax.random.split(k)
            a = jax.random.randint(ka, (4,), 0, env.num_actions)
            state, out = jax.vmap(step_fn)(jax.random.split(ks, 4), state, a)
            return state, out + (state.e_fish_count + state.e_subs_count + state.divers_count,
                                 state.e_fish, state.f_bullets)

        return jax.lax.scan(body, state, jax.random.split(key, 400))[1]

    a = jax.jit(lambda k: roll(ours, k))(jax.random.PRNGKey(0))
    b = jax.jit(lambda k: roll(theirs, k))(jax.random.PRNGKey(0))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert float(jnp.sum(a[2])) >= 1  # an episode ended: resets were exercised
    assert int(jnp.max(a[3])) >= 3 and float(jnp.sum(a[1])) > 0  # entities lived, something was hit


def test_seaquest_gather_switch_reaches_every_later_trace(monkeypatch):
    """``make_env`` is cached and gymnax jits its step with ``self`` static: the adapter must trace
    gymnax's step afresh each time, or switching ``SEAQUEST_GATHER`` in one process (what
    ``bench_minatar.py --field seaquest_gather --values off,on`` does) would compile the first
    setting twice."""
    env = envs.make_env("Seaquest-MinAtar")
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    state = jax.vmap(env.reset)(keys)[1]

    def scatters(flag):
        monkeypatch.setattr(envs, "SEAQUEST_GATHER", flag)
        lowered = jax.jit(jax.vmap(env.step)).lower(keys, state, jnp.zeros(4, jnp.int32))
        return lowered.as_text().count("scatter")

    off, on, off_again = scatters(False), scatters(True), scatters(False)
    assert on < off == off_again


# ------------------------------------------------------------------ pooled resets (reset_pool=True)
@functools.cache
def _pooled_rollout(name, steps, refresh):
    """A jitted ``seed -> per-step arrays``: ``steps`` random steps of 3 lanes of the pooled
    adapter, each beside gymnax's own auto-resetting step from the same state with the same key,
    and the pooled state's ``refresh_starts`` after every step when ``refresh``."""
    import gymnax

    raw, params = gymnax.make(name)
    pooled = envs.make_env(name, reset_pool=True)
    lanes = 3

    def body(state, key):
        ka, ks, kr = jax.random.split(key, 3)
        a = jax.random.randint(ka, (lanes,), 0, pooled.num_actions)
        keys = jax.random.split(ks, lanes)
        _, _, g_r, g_term, g_trunc, g_info = jax.vmap(raw.step, (0, 0, 0, None))(
            keys, state.inner, a, params)
        new, st = jax.vmap(pooled.step)(keys, state, a)
        if refresh:
            new = jax.vmap(pooled.refresh_starts)(jax.random.split(kr, lanes), new)
        return new, dict(ours=(st.final_obs, st.reward, st.terminated, st.truncated),
                         gymnax=(g_info["final_observation"], g_r, g_term, g_trunc & ~g_term),
                         ended=g_term | g_trunc, obs=st.obs, kept=state.next_obs,
                         fresh=new.next_start_fresh)

    def run(seed):
        key = jax.random.PRNGKey(seed)
        _, state = jax.vmap(pooled.reset)(jax.random.split(key, lanes))
        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    return jax.jit(run)


def _pooled_against_gymnax(name, seed, steps, refresh, exact):
    """Per step and lane: whether the pooled transition (final observation, reward, terminated,
    truncated) is gymnax's (bit for bit if ``exact``, else to float32 rounding: XLA may fuse the
    two steps of one program differently), whether an episode ended, whether the next observation
    is the kept start where one did and the continued episode's elsewhere; the kept starts; and
    whether each kept start is unused after the step."""
    out = jax.tree.map(np.asarray, _pooled_rollout(name, steps, refresh)(seed))
    same = ((lambda x, y: x == y) if exact else
            (lambda x, y: np.isclose(x, y, rtol=1e-6, atol=1e-7) if x.dtype.kind == "f" else x == y))
    lanes = out["ended"].shape[1]
    per_lane = lambda m: m.reshape(m.shape[0], lanes, -1).all(axis=-1)  # noqa: E731
    agree = np.ones_like(out["ended"])
    for x, y in zip(out["ours"], out["gymnax"], strict=True):
        agree &= per_lane(same(x, y))
    ended = out["ended"]
    swapped = per_lane(out["obs"] == out["kept"])
    continued = per_lane(same(out["obs"], out["ours"][0]))
    return agree, ended, np.where(ended, swapped, continued), out["kept"], out["fresh"]


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_pooled_reset_steps_are_gymnax_steps_and_swap_in_the_kept_start(seed):
    """CartPole (episodes of tens of steps): every transition of the pooled adapter is gymnax's;
    a step that ends an episode hands out the kept start, any other continues; after a refresh
    every kept start is unused, and the starts handed out at a lane's successive ends differ (a
    fresh draw each time)."""
    agree, ended, right_obs, kept, fresh = _pooled_against_gymnax("CartPole-v1", seed, 300, True, False)
    assert agree.all() and right_obs.all() and fresh.all()
    assert ended.sum() >= 10  # the property was exercised
    for lane in range(ended.shape[1]):
        starts = kept[ended[:, lane], lane]
        assert len({tuple(s) for s in starts}) == len(starts)


def test_pooled_reset_without_refresh_reuses_the_kept_start():
    """Never refreshed, a lane starts every episode from the one kept start (the documented price
    of refreshing only every K steps)."""
    agree, ended, right_obs, kept, fresh = _pooled_against_gymnax("CartPole-v1", 0, 200, False, False)
    assert agree.all() and right_obs.all()
    for lane in range(ended.shape[1]):
        starts = kept[ended[:, lane], lane]
        assert len(starts) >= 2 and len({tuple(s) for s in starts}) == 1
    assert not fresh[-1].any()


def test_pooled_reset_minatar_matches_gymnax_bit_for_bit():
    """Breakout (integer game logic, boolean planes): the same check, bit for bit."""
    agree, ended, right_obs, _, _ = _pooled_against_gymnax("Breakout-MinAtar", 1, 400, True, True)
    assert agree.all() and right_obs.all() and ended.sum() >= 3


def test_gymnax_env_rejects_brax_only_arguments():
    from anstep_jax.config import ConfigError

    with pytest.raises(ConfigError, match="gymnax env 'CartPole-v1' takes no episode_length argument"):
        envs.make_env("CartPole-v1", episode_length=10)


@pytest.mark.parametrize("reset_pool", [False, True])
def test_pendulum_time_limit_is_a_truncation_with_its_final_observation(reset_pool):
    """Pendulum-v1 never terminates; its 200-step limit is ``truncated`` (not ``terminated``) at
    exactly step 200, and that step's ``final_obs`` is the ending episode's last observation (what
    SAC bootstraps from), not the next episode's first, which ``obs`` holds. Before it,
    ``final_obs`` is ``obs``."""
    env = envs.make_env("Pendulum-v1", reset_pool=reset_pool)
    limit = env.max_episode_steps
    assert limit == 200

    def body(state, key):
        new, st = env.step(key, state, jnp.zeros(env.num_actions))
        return new, (st.obs, st.final_obs, st.terminated, st.truncated, jnp.cos(getattr(state, "inner", state).theta))

    _, state = env.reset(jax.random.PRNGKey(0))
    _, (obs, final, term, trunc, cos_before) = jax.jit(
        lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(1), limit + 5)))(state)
    obs, final, term, trunc = map(np.asarray, (obs, final, term, trunc))
    assert not term.any()
    np.testing.assert_array_equal(np.flatnonzero(trunc), [limit - 1])
    np.testing.assert_array_equal(obs[: limit - 1], final[: limit - 1])
    assert not np.allclose(obs[limit - 1], final[limit - 1])
    # the final observation continues the episode: one 0.05 s step at |theta_dot| <= 8 moves
    # theta by at most 0.4, so cos(theta) by at most 0.4 (the next episode's angle is random)
    assert abs(final[limit - 1, 0] - float(cos_before[limit - 1])) <= 0.4 + 1e-5
