"""Ground-truth ``q_pi`` by Monte Carlo from restored simulator states (paper Sec. 4.1, Eq. 2).

The error of a target (paper Eq. 2) is measured against the true value of the *current* policy,
``q_pi(s, a) = E_pi[sum_t gamma^t r_t | s_0 = s, a_0 = a]``.  We estimate it the direct way: restore
the simulator state stored with the transition, take ``a``, then follow the current pi for ``H``
steps, where ``H`` is the first horizon with ``gamma^H < tol`` (1e-3 by default), and average the
discounted returns of ``K`` independent rollouts.  Every estimate comes with its Monte-Carlo
standard error ``std / sqrt(K)``; truncating at H adds a bias of at most ``gamma^H * max|r| /
(1 - gamma)`` which :func:`truncation_bias_bound` reports.

Everything is pure and vmapped: one call rolls out ``B x K`` trajectories of ``H`` steps.

The agent is seen through :class:`AnalysisModel`, a handful of pure functions (simulator step
without reset or time limit, pi, the learned ``V_Q``, ``log pi``), so the same code measures the
tabular agent and SAC.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array


@dataclass(frozen=True)
class AnalysisModel:
    """What the analysis needs of an agent and its environment (all pure, single-sample).

    Attributes:
      sim_step: ``(key, env_state, action) -> (obs, next_env_state, reward, terminated)``, the raw
        dynamics with no auto-reset and no time limit (the agents bootstrap through time limits,
        so their values are infinite-horizon values).
      obs_of: ``env_state -> obs``.
      sample_pi: ``(params, key, obs) -> action``, the current target policy pi.
      value: ``(params, key, obs) -> V_Q(s) = E_{a ~ pi(s)} Q(s, a)``, the learned bootstrap value
        of paper Eq. 1 (may be a one-sample estimate for continuous actions).
      log_pi: ``(params, obs, action) -> log pi(a|s)`` (paper Fig. 2).
      gamma: the discount.
      name: a label for tables and plots.
      state_bonus: optional ``(params, key, obs) -> b(s)``, a reward paid at every state of a
        trajectory from ``(s, a)`` *after the first* (and at the first when the first action is
        drawn from pi, i.e. for ``v_pi``).  ``None`` for plain returns.  Soft RL (SAC): ``b(s) =
        alpha H(pi(.|s))``, so that ``q_pi`` is the soft Q-value ``r + gamma E[V(s')]`` with
        ``V(s) = E_pi Q(s, a) + alpha H(pi(.|s))``.  The same bonus is added to the stored window's
        rewards at steps ``k >= 1`` (:func:`anstep_jax.analysis.decomposition.error_terms`) and
        ``value`` must then include it too.
    """

    sim_step: Callable[[Array, Any, Array], tuple[Array, Any, Array, Array]]
    obs_of: Callable[[Any], Array]
    sample_pi: Callable[[Any, Array, Array], Array]
    value: Callable[[Any, Array, Array], Array]
    log_pi: Callable[[Any, Array, Array], Array]
    gamma: float
    name: str = "agent"
    state_bonus: Callable[[Any, Array, Array], Array] | None = None


def horizon(gamma: float, tol: float = 1e-3) -> int:
    """Smallest ``H`` with ``gamma^H < tol`` (the MC rollout length)."""
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"horizon needs 0 < gamma < 1, got {gamma}")
    h = max(1, math.ceil(math.log(tol) / math.log(gamma)))
    while gamma**h >= tol:
        h += 1
    return h


def truncation_bias_bound(gamma: float, h: int, max_abs_reward: float) -> float:
    """Bound on the bias of cutting the discounted sum at ``h`` steps:
    ``gamma^h * max|r| / (1 - gamma)``."""
    return gamma**h * max_abs_reward / (1.0 - gamma)


def rollout(model: AnalysisModel, params, key: Array, env_state, first_action: Array | None,
            length: int, record: int = 0) -> tuple[Array, Array, Array, Array]:
    """One trajectory of the current pi from a restored state, ``length`` steps.

    Step 0 takes ``first_action`` (or a sample of pi when ``None``); every later step samples pi.
    The discounted return is accumulated in the loop carry (memory does not grow with
    ``length``); the first ``record`` steps are also returned step by step, for the fresh
    trajectory ``tau~`` of the approximation-error target (paper Sec. 4.1).

    Returns:
      ret: ``sum_{k<length} gamma^k r_k`` (rewards after a terminal count as zero; ``r_k``
        includes ``model.state_bonus`` where the model has one).
      rewards: [record] ``r~_k``.
      alive: [record + 1] ``prod_{j<k} (1 - terminated_j)``, for the state *before* step k.
      values: [record + 1] ``V_Q(s~_k)`` of the state before step k (index ``record`` is the
        state after ``record`` steps; it is evaluated however long ``length`` is).
    """
    if record > length:
        raise ValueError(f"record ({record}) must be <= length ({length})")
    gamma = jnp.float32(model.gamma)

    def step(carry, k):
        state, alive, disc, ret, i = carry
        k_pi, k_v, k_env = k[0], k[1], k[2]
        obs = model.obs_of(state)
        a = model.sample_pi(params, k_pi, obs)
        if first_action is not None:
            a = jnp.where(i == 0, jnp.asarray(first_action, a.dtype), a)
        _, nxt, reward, terminated = model.sim_step(k_env, state, a)
        reward = jnp.asarray(reward, jnp.float32)
        if model.state_bonus is not None:  # own key stream: plain models keep their samples
            bonus = model.state_bonus(params, jax.random.fold_in(k_pi, 1), obs)
            if first_action is not None:
                bonus = jnp.where(i == 0, 0.0, bonus)
            reward = reward + bonus
        reward = reward * alive
        new_alive = alive * (1.0 - jnp.asarray(terminated, jnp.float32))
        out = (reward, alive, k_v, obs)
        return (nxt, new_alive, disc * gamma, ret + disc * reward, i + 1), out

    carry = (env_state, jnp.float32(1.0), jnp.float32(1.0), jnp.float32(0.0), jnp.int32(0))
    key_rec, key_tail, key_last = jax.random.split(key, 3)

    def step_keys(k, n):  # one vectorised split for all steps: [n, 3, key]
        return jax.random.split(k, n * 3).reshape((n, 3) + k.shape)

    if record > 0:
        carry, (rewards, alive, v_keys, obs) = jax.lax.scan(step, carry, step_keys(key_rec, record))
        values = jax.vmap(lambda kk, o: model.value(params, kk, o))(v_keys, obs)
    else:
        rewards = alive = values = jnp.zeros((0,), jnp.float32)
    state_r, alive_r = carry[0], carry[1]
    v_r = model.value(params, key_last, model.obs_of(state_r))
    alive = jnp.concatenate([alive, alive_r[None]])
    values = jnp.concatenate([values, v_r[None]])
    if length > record:
        carry, _ = jax.lax.scan(lambda c, k: (step(c, k)[0], None), carry,
                                step_keys(key_tail, length - record))
    return carry[3], rewards, alive, values


def discounted_sum(rewards: Array, gamma: float) -> Array:
    """``sum_k gamma^k r_k`` over the last axis."""
    powers = gamma ** jnp.arange(rewards.shape[-1], dtype=jnp.float32)
    return jnp.sum(rewards * powers, axis=-1)


def mc_estimate(model: AnalysisModel, params, key: Array, env_state, first_action: Array | None,
                h: int, k: int) -> tuple[Array, Array]:
    """MC ground truth of one state(-action): ``(mean, standard error)`` over ``k`` rollouts.

    With an action: ``q_pi(s, a)``; with ``first_action=None``: ``v_pi(s) = E_{a~pi} q_pi(s, a)``.
    """
    returns = jax.vmap(lambda kk: rollout(model, params, kk, env_state, first_action, h)[0])(
        jax.random.split(key, k))
    return mean_and_se(returns)


def mean_and_se(x: Array, axis: int = 0) -> tuple[Array, Array]:
    """Mean and standard error ``std(ddof=1) / sqrt(count)`` along ``axis`` (se 0 for one sample)."""
    count = x.shape[axis]
    mean = jnp.mean(x, axis=axis)
    if count < 2:
        return mean, jnp.zeros_like(mean)
    return mean, jnp.std(x, axis=axis, ddof=1) / jnp.sqrt(count)


def mc_q_batch(model: AnalysisModel, params, key: Array, env_states, actions: Array | None,
               h: int, k: int, sample_chunk: int | None = None) -> tuple[Array, Array]:
    """:func:`mc_estimate` vmapped over a batch ``[B]`` of states (and actions), ``sample_chunk``
    states at a time (``None``: all at once; the results are the same)."""
    batch = jax.tree.leaves(env_states)[0].shape[0]
    keys = jax.random.split(key, batch)
    chunk = batch if sample_chunk is None else max(1, min(int(sample_chunk), batch))
    if actions is None:
        return jax.lax.map(lambda ks: mc_estimate(model, params, ks[0], ks[1], None, h, k),
                           (keys, env_states), batch_size=chunk)
    return jax.lax.map(lambda ksa: mc_estimate(model, params, ksa[0], ksa[1], ksa[2], h, k),
                       (keys, env_states, actions), batch_size=chunk)
