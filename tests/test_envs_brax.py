"""brax-on-MJX adapter: time-limit truncation, final observations, fresh (not cached) resets.

MJX compiles slowly on CPU (tens of seconds per program), so the whole module shares ONE compiled
rollout of inverted_pendulum with a 5-step time limit.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")
pytest.importorskip("mujoco.mjx")

from anstep_jax import envs, envs_brax  # noqa: E402

EPISODE = 5
STEPS = 17
# Lane 0 does nothing (the pole stays up for > 5 steps: truncations), lanes 1, 2 push hard (the
# pole falls: terminations before the time limit).
ACTIONS = np.array([[0.0], [1.0], [-1.0]], np.float32)


@functools.cache
def rollout(reset_pool: bool = False, refresh_every: int = 0):
    """``STEPS`` steps of 3 lanes; with ``reset_pool``, ``refresh_starts`` every ``refresh_every``
    steps (0: never)."""
    env = envs_brax.make("inverted_pendulum", episode_length=EPISODE, reset_pool=reset_pool)
    lanes = ACTIONS.shape[0]

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        obs0, state = jax.vmap(env.reset)(jax.random.split(k0, lanes))

        def body(state, x):
            it, k = x
            state, st = jax.vmap(env.step)(jax.random.split(k, lanes), state, jnp.asarray(ACTIONS))
            if refresh_every:
                keys = jax.random.split(jax.random.fold_in(k, 1), lanes)
                state = jax.lax.cond(it % refresh_every == 0,
                                     lambda s: jax.vmap(env.refresh_starts)(keys, s), lambda s: s, state)
            return state, st

        _, steps = jax.lax.scan(body, state, (jnp.arange(STEPS), jax.random.split(k1, STEPS)))
        return obs0, steps

    obs0, steps = run(jax.random.PRNGKey(0))
    return env, np.asarray(obs0), jax.tree.map(np.asarray, steps)


def test_adapter_fields():
    env, obs0, _ = rollout()
    assert env.family == "brax" and not env.discrete
    assert env.num_actions == 1 and env.obs_shape == (4,) and obs0.shape == (3, 4)
    assert (env.action_low, env.action_high) == (-1.0, 1.0)
    assert env.max_episode_steps == EPISODE
    assert env.obs_storage_dtype == jnp.float32
    assert envs.make_env("inverted_pendulum", episode_length=EPISODE).family == "brax"


def test_truncation_at_time_limit_and_termination_exclusive():
    _, _, st = rollout()
    term, trunc = st.terminated, st.truncated  # [STEPS, lanes]
    assert not np.any(term & trunc)
    # Episode lengths per lane from the end flags: every episode ends by the time limit.
    for lane in range(3):
        t_in_episode = 0
        for t in range(STEPS):
            t_in_episode += 1
            if trunc[t, lane]:
                assert t_in_episode == EPISODE
            if term[t, lane] or trunc[t, lane]:
                t_in_episode = 0
            assert t_in_episode < EPISODE
    assert trunc[:, 0].sum() == STEPS // EPISODE and not term[:, 0].any()
    assert term[:, 1].any() and term[:, 2].any()
    assert np.all(st.reward == 1.0)


def test_final_obs_and_fresh_resets():
    _, obs0, st = rollout()
    ended = st.terminated | st.truncated
    # Inside an episode the next observation is the one acted on next.
    np.testing.assert_array_equal(st.final_obs[~ended], st.obs[~ended])
    # At an end, final_obs is the ending step's observation and obs the next episode's first.
    assert np.all(np.any(st.final_obs[ended] != st.obs[ended], axis=-1))
    # Terminal observations are past the pole-angle limit (|obs[1]| > 0.2), fresh ones are near 0.
    assert np.all(np.abs(st.final_obs[st.terminated][:, 1]) > 0.2)
    starts = st.obs[ended]
    assert np.all(np.abs(starts) <= 0.011)
    # Every restart is a new random initial state (brax's AutoResetWrapper would repeat obs0).
    first = {lane: obs0[lane] for lane in range(3)}
    for t, lane in zip(*np.nonzero(ended), strict=True):
        assert np.any(st.obs[t, lane] != first[lane])
    assert len({tuple(np.round(s, 7)) for s in starts}) == len(starts)


def test_swimmer_builds_on_mjx():
    env = envs_brax.make("swimmer", episode_length=1000)
    assert env.obs_shape == (8,) and env.num_actions == 2 and env.max_episode_steps == 1000
    benv = envs_brax.make_brax_env("swimmer")
    assert benv.backend == "mjx" and float(benv.dt) == pytest.approx(0.04)


def test_pooled_resets_refreshed_every_step_are_fresh():
    env, obs0, st = rollout(reset_pool=True, refresh_every=1)
    assert env.refresh_starts is not None and envs_brax.make("inverted_pendulum").refresh_starts is None
    _, _, ref = rollout()
    # Episode ends, termination/truncation split and final observations behave as without a pool.
    np.testing.assert_array_equal(st.truncated[:, 0], ref.truncated[:, 0])
    ended = st.terminated | st.truncated
    np.testing.assert_array_equal(st.final_obs[~ended], st.obs[~ended])
    assert np.all(np.any(st.final_obs[ended] != st.obs[ended], axis=-1))
    starts = st.obs[ended]
    assert np.all(np.abs(starts) <= 0.011)  # drawn from the task's initial-state distribution
    assert len({tuple(np.round(s, 7)) for s in starts} | {tuple(np.round(o, 7)) for o in obs0}) == len(starts) + 3


def test_pooled_resets_without_refresh_reuse_the_start():
    """The documented limit: two episode ends between refreshes start from the same state."""
    _, _, st = rollout(reset_pool=True)
    lane0_starts = st.obs[st.truncated[:, 0], 0]  # lane 0 truncates every EPISODE steps
    assert len(lane0_starts) >= 2
    np.testing.assert_array_equal(lane0_starts[0], lane0_starts[1])


def test_env_state_checkpoints_despite_zero_size_leaves(tmp_path):
    """MJX states hold zero-size arrays (``pipeline_state.act`` without activation actuators),
    which orbax refuses to save; the run's checkpoint helpers store them as None and refill them."""
    from anstep_jax import run as run_lib

    env = envs_brax.make("inverted_pendulum", episode_length=EPISODE)
    _, state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert any(x.size == 0 for x in jax.tree.leaves(state))
    manager = run_lib.checkpoint_manager(tmp_path)
    manager.save(1, args=run_lib.save_args(state), force=True)
    manager.close()
    back, step = run_lib.restore_checkpoint(tmp_path, abstract_state=jax.eval_shape(lambda: state))
    assert step == 1
    assert jax.tree.structure(back) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(back), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_making_an_mjx_env_prints_no_warp_noise():
    """mujoco.mjx prints "Failed to import warp" on stdout where Warp is absent (it would land in
    the middle of a run's results table); building an env drops those lines."""
    import subprocess
    import sys

    code = "from anstep_jax import envs_brax; print(envs_brax.make_brax_env('hopper').action_size)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "3"
