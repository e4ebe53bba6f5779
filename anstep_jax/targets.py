"""Variable-n bootstrapped targets computed in one pass: fixed n, adaptive n, Retrace.

Every function here is pure, jittable and vectorised over a batch axis ``B`` with a window axis
``T`` (the longest n any sample may use).  ``n`` is *data*, never a static argument, so one compiled
program serves every fixed n, every adaptive ``(n_max, decay)`` and every seed.

Notation follows the paper ("Adaptive N-step Bootstrapping with Off-policy Data"):

* Eq. 1, the n-step return,
  ``G^n = sum_{k<n} (prod_{j<k} d_j) r_k + (prod_{j<n} d_j) V(s_n)``,
  with per-step discounts ``d_j = gamma * (1 - terminated_j)``.
* Eq. 7 / Algorithm 1, the adaptive n from policy age ``p``,
  ``n(p) = round(n_max * exp(-ln(n_max) * min(1, p / d)))``.
* Retrace (Munos et al. 2016), the paper's baseline, over the same window with traces
  ``c_k = lambda * min(1, pi(a_k|s_k) / mu(a_k|s_k))``.

A fixed n is the adaptive rule with ``decay = inf`` (then ``n(p) = n_max`` for every age), which is
how the trainers share one program between fixed and adaptive targets.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

Array = jax.Array


def adaptive_n(policy_age: Array, n_max: Array | int, decay: Array | float) -> Array:
    """Adaptive n of paper Eq. 7 / Algorithm 1, elementwise over ``policy_age``.

    ``n = round(n_max * exp(-ln(n_max) * min(1, policy_age / decay)))``, clipped to ``[1, n_max]``.
    Fresh data (age 0) gets ``n_max``; data at least ``decay`` updates old gets 1.  ``decay`` may be
    ``inf`` (a fixed n of ``n_max``).  Ages below zero are treated as zero.  Rounding is half to
    even, like Python's ``round``.

    Args:
      policy_age: learner updates between acting and now, any shape, int or float.
      n_max: the largest n (scalar or broadcastable), >= 1.
      decay: the age ``d`` at which n reaches 1 (scalar or broadcastable), > 0; ``inf`` allowed.

    Returns:
      int32 array of the broadcast shape, values in ``[1, n_max]``.
    """
    age = jnp.maximum(jnp.asarray(policy_age, jnp.float32), 0.0)
    n_max_f = jnp.asarray(n_max, jnp.float32)
    frac = jnp.minimum(1.0, age / jnp.asarray(decay, jnp.float32))
    n = jnp.round(n_max_f * jnp.exp(-jnp.log(n_max_f) * frac))
    return jnp.clip(n, 1.0, n_max_f).astype(jnp.int32)


def nstep_return(rewards: Array, discounts: Array, n: Array, bootstrap: Array) -> Array:
    """Per-sample n-step return (paper Eq. 1) in one pass over the window.

    ``G_b = sum_{k<n_b} (prod_{j<k} discounts_bj) rewards_bk + (prod_{j<n_b} discounts_bj) bootstrap_b``

    Args:
      rewards: [B, T] rewards ``r_0 .. r_{T-1}`` of each sample's window.
      discounts: [B, T] ``gamma * (1 - terminated_j)``.
      n: [B] int, each in ``[1, T]``: how many rewards to sum before bootstrapping.
      bootstrap: [B] value of ``s_n`` (``V(s_{t+n})``), already evaluated at each sample's n.

    Returns:
      [B] float targets.  No Python loop over T; changing ``n`` never recompiles.
    """
    chex.assert_rank([rewards, discounts, n, bootstrap], [2, 2, 1, 1])
    chex.assert_equal_shape([rewards, discounts])
    chex.assert_equal_shape_prefix([rewards, n, bootstrap], 1)
    chex.assert_type([rewards, discounts, n, bootstrap], [float, float, int, float])
    window = rewards.shape[1]
    in_window = jnp.arange(window)[None, :] < n[:, None]
    # Discounts past n are replaced by 1 so the inclusive product's last entry is prod_{j<n} d_j.
    d = jnp.where(in_window, discounts, 1.0)
    inclusive = jnp.cumprod(d, axis=1)
    exclusive = jnp.concatenate([jnp.ones_like(inclusive[:, :1]), inclusive[:, :-1]], axis=1)
    rewards_sum = jnp.sum(jnp.where(in_window, exclusive * rewards, 0.0), axis=1)
    return rewards_sum + inclusive[:, -1] * bootstrap


def nstep_return_in_episode(
    rewards: Array, n: Array, bootstrap: Array, gamma: float | Array, terminal: Array
) -> Array:
    """Eq. 1 on a window that no episode end crosses before step ``n - 1``: the masked-discount
    kernel, one weighted sum per sample.

    ``G_b = sum_{k<n_b} gamma^k rewards_bk + gamma^{n_b} (1 - terminal_b) bootstrap_b``

    This is :func:`nstep_return` with ``discounts_j = gamma * (1 - terminated_j)`` whenever no step
    ``j < n - 1`` is terminal, which :func:`anstep_jax.buffer.sample` guarantees by clipping ``n``
    to the episode end: then ``prod_{j<k} d_j = gamma^k`` for ``k < n`` and
    ``prod_{j<n} d_j = gamma^n (1 - terminated_{n-1})``.  The discount product is a constant
    vector ``gamma^k`` masked by ``k < n``, so there is no cumulative product over the window: the
    window's rewards are read once, by one reduction (XLA fuses the window gather into it), and
    the terminal flags only at step ``n - 1``.

    Args:
      rewards: [B, T] rewards of each sample's window.
      n: [B] int in ``[1, T]``.
      bootstrap: [B] value of ``s_n``.
      gamma: scalar discount.
      terminal: [B] 1.0 (or True) where step ``n - 1`` is a true terminal (no bootstrap).
    """
    chex.assert_rank([rewards, n, bootstrap, terminal], [2, 1, 1, 1])
    chex.assert_equal_shape_prefix([rewards, n, bootstrap, terminal], 1)
    chex.assert_type([rewards, n, bootstrap], [float, int, float])
    window = rewards.shape[1]
    gamma = jnp.asarray(gamma, rewards.dtype)
    k = jnp.arange(window)
    powers = (gamma ** k.astype(rewards.dtype))[None, :]
    # A select, not a 0 weight: whatever lies past n (stale slots, NaN) never reaches the sum.
    rewards_sum = jnp.sum(jnp.where(k[None, :] < n[:, None], powers * rewards, 0.0), axis=1)
    # A select again: a terminal's bootstrap (whatever it holds, NaN included) is never used.
    tail = jnp.where(jnp.asarray(terminal, bool), 0.0, gamma ** n.astype(rewards.dtype) * bootstrap)
    return rewards_sum + tail


def retrace_coefficients(log_pi: Array, log_mu: Array, lambda_: float | Array) -> Array:
    """Retrace traces ``c = lambda * min(1, pi / mu)`` from log-probabilities (Munos et al. 2016)."""
    return lambda_ * jnp.minimum(1.0, jnp.exp(log_pi - log_mu))


def retrace_return(
    q_taken: Array,
    v_next: Array,
    rewards: Array,
    discounts: Array,
    traces: Array,
    n: Array,
) -> Array:
    """Retrace target for the first state-action pair of each window, truncated at ``n``.

    Recursion (Munos et al. 2016, as in ``rlax.general_off_policy_returns_from_q_and_v``):
    ``G_k = r_k + d_k (V(s_{k+1}) - c_{k+1} Q(s_{k+1}, a_{k+1}) + c_{k+1} G_{k+1})``, with
    ``G_{n-1} = r_{n-1} + d_{n-1} V(s_n)``.  Unrolled, in one pass:
    ``G_0 = Q(s_0, a_0) + sum_{k<n} (prod_{j<k} d_j c_{j+1}) delta_k``,
    ``delta_k = r_k + d_k V(s_{k+1}) - Q(s_k, a_k)``.  ``Q(s_0, a_0)`` cancels, so
    ``q_taken[:, 0]`` and ``traces[:, 0]`` do not matter.

    Args:
      q_taken: [B, T] target-network ``Q(s_k, a_k)`` of the stored actions.
      v_next: [B, T] ``V(s_{k+1}) = E_{a ~ pi} Q(s_{k+1}, a)`` (for SAC including ``-alpha log pi``).
      rewards: [B, T].
      discounts: [B, T] ``gamma * (1 - terminated_k)``.
      traces: [B, T] ``c_k = lambda * min(1, pi(a_k|s_k) / mu(a_k|s_k))``.
      n: [B] int in ``[1, T]``: trace length (the episode end and the write head clipped in).

    Returns:
      [B] Retrace targets ``G_0``.  Cost: Q and pi at every step of the window (O(T) network
      evaluations per sample), against O(1) for :func:`nstep_return`.
    """
    chex.assert_rank([q_taken, v_next, rewards, discounts, traces, n], [2, 2, 2, 2, 2, 1])
    chex.assert_equal_shape([q_taken, v_next, rewards, discounts, traces])
    chex.assert_type([q_taken, v_next, rewards, discounts, traces, n], [float] * 5 + [int])
    window = rewards.shape[1]
    in_window = jnp.arange(window)[None, :] < n[:, None]
    delta = rewards + discounts * v_next - q_taken
    # weight_k = prod_{j<k} d_j c_{j+1}; step factor f_j = d_j * c_{j+1}.
    step = discounts[:, :-1] * traces[:, 1:]
    weight = jnp.concatenate(
        [jnp.ones_like(rewards[:, :1]), jnp.cumprod(step, axis=1)], axis=1
    )
    return q_taken[:, 0] + jnp.sum(jnp.where(in_window, weight * delta, 0.0), axis=1)


def retrace_reach(traces: Array, n: Array) -> Array:
    """Retrace's reach, the steps its traces leave in use: ``sum_{k<n} prod_{1<=j<=k} c_j``.

    In the unrolled form of :func:`retrace_return` the TD error ``delta_k`` enters with weight
    ``prod_{j<k} d_j c_{j+1}``; without the discounts, that is the trace product
    ``prod_{j=1..k} c_j``.  Their sum over the window is the n of an n-step return whose
    TD errors carry the same total trace weight (the same weight, not the same bias or
    variance): ``n`` itself when every ``c = 1`` (on-policy, lambda = 1), 1 when the first trace
    is 0 (a one-step target), in ``[1, n]`` always.  Not the config's ``trace_length`` (the
    window, ``n`` here).  A diagnostic for comparing Retrace with the n of Eq. 7; it changes no
    target.

    Args:
      traces: [B, T] ``c_k = lambda * min(1, pi/mu)`` (``traces[:, 0]`` is not used).
      n: [B] int in ``[1, T]``: the window length (the episode end and the write head clipped in).

    Returns:
      [B] float reaches.
    """
    chex.assert_rank([traces, n], [2, 1])
    chex.assert_type([traces, n], [float, int])
    window = traces.shape[1]
    weight = jnp.concatenate(
        [jnp.ones_like(traces[:, :1]), jnp.cumprod(traces[:, 1:], axis=1)], axis=1
    )
    in_window = jnp.arange(window)[None, :] < n[:, None]
    return jnp.sum(jnp.where(in_window, weight, 0.0), axis=1)


def next_state_values(v_window: Array, v_bootstrap: Array, n: Array) -> Array:
    """``V(s_{k+1})`` at every window step, the ``v_next`` of :func:`retrace_return`.

    Inside the episode ``s_{k+1}`` is window step ``k + 1`` (``v_window[:, k + 1]``); at step
    ``n - 1`` it is the stored next observation (after a truncation the final one), whose value is
    ``v_bootstrap``.  Steps past ``n - 1`` are masked by :func:`retrace_return`.

    Args:
      v_window: [B, T] ``V(s_k)`` of the window's observations.
      v_bootstrap: [B] ``V`` of the bootstrap observation of step ``n - 1``.
      n: [B] int trace lengths in ``[1, T]``.
    """
    chex.assert_rank([v_window, v_bootstrap, n], [2, 1, 1])
    k = jnp.arange(v_window.shape[1])[None, :]
    v_shift = jnp.concatenate([v_window[:, 1:], jnp.zeros_like(v_window[:, :1])], axis=1)
    return jnp.where(k == (n - 1)[:, None], v_bootstrap[:, None], v_shift)


def clip_n(n: Array, max_n: Array) -> Array:
    """Effective n: the chosen n clipped to the steps the window really has (``max_n``).

    ``max_n`` counts steps up to and including the first episode end and before the write head
    (see :func:`anstep_jax.buffer.sample`).  Both are int arrays of the same shape.
    """
    return jnp.maximum(jnp.minimum(n, max_n), 1).astype(jnp.int32)
