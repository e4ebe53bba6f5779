"""One small environment adapter over gymnax and brax-on-MJX.

Every adapter exposes the same pure, single-environment functions (vectorise with ``jax.vmap``):

* ``reset(key) -> (obs, state)``
* ``step(key, state, action) -> (state, EnvStep)``, auto-resetting: ``EnvStep.obs`` is the first
  observation of a fresh episode when this step ended one, and ``EnvStep.final_obs`` is always the
  true ``s_{t+1}`` (the final observation of the episode that ended), which is what a truncated
  step bootstraps from.  ``terminated`` (a true terminal: no bootstrap) and ``truncated`` (a time
  limit: bootstrap from ``final_obs``) are separate.

gymnax 1.0 returns six values from ``env.step`` and the final observation in
``info["final_observation"]``; brax environments are wrapped in :mod:`anstep_jax.envs_brax`.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from anstep_jax.config import ConfigError

MINATAR = (
    "Breakout-MinAtar",
    "Asterix-MinAtar",
    "Freeway-MinAtar",
    "SpaceInvaders-MinAtar",
    "Seaquest-MinAtar",
)
GYMNAX_DISCRETE = MINATAR + ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
GYMNAX_CONTINUOUS = ("Pendulum-v1", "MountainCarContinuous-v0")
BRAX_ENVS = ("halfcheetah", "hopper", "walker2d", "ant", "humanoid", "swimmer", "reacher",
             "pusher", "inverted_pendulum", "inverted_double_pendulum")


@struct.dataclass
class EnvStep:
    obs: jax.Array  # observation to act on next (first obs of a new episode after an end)
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    final_obs: jax.Array  # the true s_{t+1} of this transition


@dataclass(frozen=True)
class Env:
    """A single-environment adapter (static Python object; its functions are pure)."""

    name: str
    obs_shape: tuple[int, ...]
    discrete: bool
    num_actions: int  # discrete: number of actions; continuous: action dimension
    action_low: float
    action_high: float
    max_episode_steps: int
    reset: Callable[[jax.Array], tuple[jax.Array, Any]]
    step: Callable[[jax.Array, Any, jax.Array], tuple[Any, EnvStep]]
    obs_storage_dtype: Any = jnp.float32  # dtype observations are kept in replay
    family: str = "gymnax"
    # Pooled resets (``make_env(..., reset_pool=True)``): ``refresh_starts(key, state)`` draws
    # the next episode's fresh initial state where the last one was used; agents call it between
    # blocks of K iterations (``agents.common.scan_iterations``), so the reset runs on 1/K of the steps.
    refresh_starts: Callable[[jax.Array, Any], Any] | None = None


def asterix_free_slot(key: jax.Array, state_entities: jax.Array) -> tuple[jax.Array, jax.Array]:
    """gymnax 1.0 Asterix's ``while_sample_slots`` with the same result and no ``while_loop``.

    gymnax walks a random permutation of the 8 lanes in a ``lax.while_loop`` until it finds a free
    one.  On a GPU every while-loop trip waits for the device to hand its predicate to the host, once
    per trip per environment step; this finds the same lane with one ``argmax``.  Like the loop,
    it checks permuted positions 1..7 (the loop increments before it checks) and returns position 7,
    not free, when none is free.  ``tests/test_envs.py`` checks it against gymnax's loop.
    """
    order = jax.random.permutation(key, jnp.arange(8))
    free = state_entities[order][1:] == 0
    found = jnp.any(free)
    position = jnp.where(found, 1 + jnp.argmax(free), 7)
    return order[position], found.astype(jnp.int32)


@contextlib.contextmanager
def _swapped(swaps):
    """Set each ``(module, name, value)`` of ``swaps`` for the duration, then put the originals back."""
    saved = [(mod, name, getattr(mod, name)) for mod, name, _ in swaps]
    for mod, name, value in swaps:
        setattr(mod, name, value)
    try:
        yield
    finally:
        for mod, name, value in saved:
            setattr(mod, name, value)


def _asterix_without_while_loop():
    """While tracing our Asterix step, gymnax calls :func:`asterix_free_slot` instead of its loop."""
    from gymnax.environments.minatar import asterix

    return _swapped([(asterix, "while_sample_slots", asterix_free_slot)])


# Seaquest without scatters.  gymnax 1.0's Seaquest keeps each kind of entity in a fixed buffer of
# 100 rows and compacts, appends to and draws those buffers with scatters (``.at[i].add``,
# ``.at[y, x, c].max``), about 20 per step.  Under ``vmap`` each is a batched scatter, which XLA
# runs as its own kernel.  The functions below give bit-identical results with gathers, compares
# and reductions instead (``tests/test_envs.py`` checks them against gymnax's own helpers and a
# whole rollout step for step).  On a CPU they are slower (a 240-env Seaquest step: 10.7 ms
# against gymnax's 8.2, the best of 6 alternating rounds on 2 cores; the 6-row program 0.87x), and
# on an H100 too (the 24-row program 0.92x, benchmarks/RESULTS.md session 17), so they are off:
# ``benchmarks/bench_minatar.py --config experiments/configs/minatar_seaquest.yaml --field
# seaquest_gather --values off,on`` compares them in one process.  ``SEAQUEST_GATHER = True``
# (read when a step is traced) turns them on.
SEAQUEST_GATHER = False


def _nth_true(ends: jax.Array, n: jax.Array) -> jax.Array:
    """Index of the ``n``-th True (1-based) of a mask whose running count is ``ends``, for every
    entry of ``n``: one compare of all pairs, no loop (past the last True: the mask's length)."""
    return jnp.searchsorted(ends, n, side="left", method="compare_all")


def seaquest_compact(entities: jax.Array, keep: jax.Array) -> tuple[jax.Array, jax.Array]:
    """gymnax's ``seaquest_helpers.compact``: the rows where ``keep`` holds, in order, then zeros.

    Output row ``j`` is input row ``i`` with ``cumsum(keep)[i] == j + 1`` (the first such ``i``),
    found by comparing all pairs (100 x 100) rather than scattering each row to its rank."""
    size = entities.shape[0]
    ends = jnp.cumsum(keep.astype(jnp.int32))
    rows = jnp.arange(size)
    source = jnp.minimum(_nth_true(ends, rows + 1), size - 1)
    count = ends[-1]
    return jnp.where((rows < count)[:, None], entities[source], 0).astype(entities.dtype), count


def seaquest_append_many(entities: jax.Array, count: jax.Array, new_entities: jax.Array,
                         enabled: jax.Array) -> tuple[jax.Array, jax.Array]:
    """gymnax's ``seaquest_helpers.append_many``: the enabled rows of ``new_entities`` added, in
    order, to rows ``count, count + 1, ...`` while capacity lasts (gymnax adds, it does not set)."""
    size = entities.shape[0]
    available = jnp.maximum(size - count, 0)
    ranks = jnp.cumsum(enabled.astype(jnp.int32)) - 1
    added = enabled & (ranks < available)
    ends = jnp.cumsum(added.astype(jnp.int32))
    n_added = ends[-1]
    k = jnp.arange(size) - count  # row count + k receives the k-th added row
    source = jnp.clip(_nth_true(ends, k + 1), 0, new_entities.shape[0] - 1)
    take = (k >= 0) & (k < n_added)
    delta = jnp.where(take[:, None], new_entities[source], 0)
    return (entities + delta).astype(entities.dtype), count + n_added


def _max_into_channel(observation: jax.Array, y: jax.Array, x: jax.Array, channel: int,
                      on: jax.Array) -> jax.Array:
    """``observation.at[y, x, channel].max(on.astype(dtype))`` for 0/1 values ``on`` (what
    gymnax draws), as one compare and two any-reductions over [entities, cells]."""
    height, width = observation.shape[:2]
    cell = (y * width + x)[:, None] == jnp.arange(height * width)[None, :]  # [entities, cells]
    one = jnp.any(cell & on[:, None], axis=0).reshape(height, width)  # some entity writes a 1
    zero = jnp.any(cell & ~on[:, None], axis=0).reshape(height, width)  # some entity writes a 0
    plane = observation[:, :, channel]
    plane = jnp.where(one, jnp.maximum(plane, 1), jnp.where(zero, jnp.maximum(plane, 0), plane))
    return observation.at[:, :, channel].set(plane.astype(observation.dtype))


def seaquest_draw_entities(observation: jax.Array, entities: jax.Array, count: jax.Array,
                           channel: int, trail: bool) -> jax.Array:
    """gymnax's ``seaquest_helpers.draw_entities`` without its scatter-max."""
    size, board = entities.shape[0], observation.shape[0]
    active = jnp.arange(size) < count
    x = jnp.clip(entities[:, 0], 0, board - 1)
    y = jnp.clip(entities[:, 1], 0, board - 1)
    observation = _max_into_channel(observation, y, x, channel, active)
    if not trail:
        return observation
    back_x = entities[:, 0] + jnp.where(entities[:, 2] != 0, -1, 1)
    in_bounds = (back_x >= 0) & (back_x < board)
    return _max_into_channel(observation, y, jnp.clip(back_x, 0, board - 1), 3, active & in_bounds)


def _seaquest_without_scatter():
    """While tracing our Seaquest step (if ``SEAQUEST_GATHER``), gymnax's Seaquest and its helpers
    call the scatter-free functions above in place of ``compact``, ``append_many`` and
    ``draw_entities``."""
    from gymnax.environments.minatar import seaquest, seaquest_helpers

    return _swapped([(mod, name, fn) for mod in (seaquest, seaquest_helpers)
                     for name, fn in (("compact", seaquest_compact), ("append_many", seaquest_append_many),
                                      ("draw_entities", seaquest_draw_entities)) if SEAQUEST_GATHER])


_TRACING = {"Asterix-MinAtar": _asterix_without_while_loop, "Seaquest-MinAtar": _seaquest_without_scatter}


@struct.dataclass
class GymnaxPoolState:
    """A gymnax env's state with the first step of its next episode kept aside (``reset_pool``)."""

    inner: Any  # the gymnax EnvState of the current episode
    next_obs: jax.Array  # first observation of the next episode
    next_state: Any  # its gymnax EnvState
    next_start_fresh: jax.Array  # bool: the kept start has not been used yet


def _gymnax_env(name: str, reset_pool: bool = False) -> Env:
    """Adapter over the gymnax env ``name``.

    ``reset_pool=False``: gymnax's own auto-resetting ``step``, which computes ``reset_env`` at
    every step and selects it where the episode ended (under ``vmap``, for every env on every step).
    ``reset_pool=True``: each env keeps the first observation and state of its next episode, drawn
    by ``Env.refresh_starts`` (which the agent calls every K steps); ``step`` runs gymnax's
    ``step_env`` and its time limit and only swaps the kept start in.  Every transition is
    gymnax's (the same key split; ``tests/test_envs.py``: bit for bit on MinAtar, to float32
    rounding on CartPole, where XLA may fuse the two programs differently).  An env whose episode
    ends twice between two refreshes starts the second from the same state as the first.
    """
    import gymnax

    env, params = gymnax.make(name)
    tracing = _TRACING.get(name, contextlib.nullcontext)
    # gymnax jits ``reset`` and ``step`` with ``self`` static, so their first trace is kept for the
    # life of ``env`` (one per process: ``make_env`` is cached) and a patch made while tracing a
    # later program (``SEAQUEST_GATHER`` switched, as ``bench_minatar.py --field seaquest_gather``
    # does) would never reach it.  Call the functions under the jit; the caller's jit compiles them.
    gymnax_reset = getattr(type(env).reset, "__wrapped__", type(env).reset)
    gymnax_step = getattr(type(env).step, "__wrapped__", type(env).step)

    def env_step(obs, reward, terminated, truncated, final_obs):
        terminated = jnp.asarray(terminated, jnp.bool_)
        truncated = jnp.logical_and(jnp.asarray(truncated, jnp.bool_), ~terminated)
        return EnvStep(obs=obs, reward=jnp.asarray(reward, jnp.float32), terminated=terminated,
                       truncated=truncated, final_obs=final_obs)

    def reset(key):
        with tracing():
            return gymnax_reset(env, key, params)

    def step(key, state, action):
        with tracing():
            obs, state, reward, terminated, truncated, info = gymnax_step(env, key, state, action, params)
        return state, env_step(obs, reward, terminated, truncated, info["final_observation"])

    def pooled_reset(key):
        k_now, k_next = jax.random.split(key)
        obs, inner = reset(k_now)
        next_obs, next_state = reset(k_next)
        return obs, GymnaxPoolState(inner=inner, next_obs=next_obs, next_state=next_state,
                                    next_start_fresh=jnp.bool_(True))

    def pooled_step(key, state: GymnaxPoolState, action):
        key_step, _ = jax.random.split(key)  # gymnax's own split: the same transition
        with tracing():
            obs_st, inner_st, reward, terminated, _ = env.step_env(key_step, state.inner, action, params)
            truncated = env.is_truncated(inner_st, params)
        ended = jnp.logical_or(terminated, truncated)
        inner = jax.tree.map(lambda a, b: jax.lax.select(ended, a, b), state.next_state, inner_st)
        obs = jax.lax.select(ended, state.next_obs, obs_st)
        state = state.replace(inner=inner, next_start_fresh=state.next_start_fresh & ~ended)
        return state, env_step(obs, reward, terminated, truncated, obs_st)

    def refresh_starts(key, state: GymnaxPoolState) -> GymnaxPoolState:
        next_obs, next_state = reset(key)
        keep = state.next_start_fresh
        pick = functools.partial(jax.tree.map, lambda old, new: jnp.where(keep, old, new))
        return state.replace(next_obs=pick(state.next_obs, next_obs),
                             next_state=pick(state.next_state, next_state),
                             next_start_fresh=jnp.bool_(True))

    obs, _ = jax.eval_shape(reset, jax.random.PRNGKey(0))
    space = env.action_space(params)
    discrete = name in GYMNAX_DISCRETE
    return Env(
        name=name,
        obs_shape=tuple(obs.shape),
        discrete=discrete,
        num_actions=int(space.n) if discrete else int(space.shape[0]),
        action_low=0.0 if discrete else float(jnp.min(space.low)),
        action_high=0.0 if discrete else float(jnp.max(space.high)),
        max_episode_steps=int(params.max_steps_in_episode),
        reset=pooled_reset if reset_pool else reset,
        step=pooled_step if reset_pool else step,
        # MinAtar observations are 0/1 planes: keep them as bytes in replay (4x less memory).
        obs_storage_dtype=jnp.bool_ if name in MINATAR else jnp.float32,
        family="gymnax",
        refresh_starts=refresh_starts if reset_pool else None,
    )


KNOWN_ENVS = GYMNAX_DISCRETE + GYMNAX_CONTINUOUS + BRAX_ENVS


def check_env_name(name: str, discrete: bool | None = None) -> None:
    """Raise ConfigError for an unknown env (or one of the wrong action kind) before compiling."""
    if name not in KNOWN_ENVS:
        kinds = {True: GYMNAX_DISCRETE,  # the envs this agent can use, not every env we know
                 False: tuple(e for e in KNOWN_ENVS if e not in GYMNAX_DISCRETE)}.get(discrete, KNOWN_ENVS)
        raise ConfigError(f"unknown env {name!r}; choose one of: {', '.join(kinds)}")
    if discrete is True and name not in GYMNAX_DISCRETE:
        raise ConfigError(f"env {name!r} has continuous actions; DQN needs one of: "
                          f"{', '.join(GYMNAX_DISCRETE)}")
    if discrete is False and name in GYMNAX_DISCRETE:
        raise ConfigError(f"env {name!r} has discrete actions; use `anstep dqn` or a continuous env")


@functools.cache
def make_env(name: str, **kwargs) -> Env:
    """Build the adapter for ``name`` (gymnax id or brax MJX task)."""
    check_env_name(name)
    if name in BRAX_ENVS:
        from anstep_jax import envs_brax

        return envs_brax.make(name, **kwargs)
    unknown = set(kwargs) - {"reset_pool"}
    if unknown:
        raise ConfigError(f"gymnax env {name!r} takes no {', '.join(sorted(unknown))} argument")
    return _gymnax_env(name, **kwargs)
