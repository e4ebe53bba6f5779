"""The error decomposition of paper Sec. 4.1, per n and per policy-age bucket (Figures 1-3).

For a replayed pair ``(s, a)`` with stored behaviour trajectory ``tau`` and the current agent
(pi, Q), and each n (paper Eq. 1-3):

* total error          ``E(G^n)            = E_mu[G^n_{pi,Q;tau}   - q_pi(s,a)]``   (Eq. 2)
* off-policy bias      ``E_offpolicy(G^n)  = E_mu[G^n_{pi,q_pi;tau} - q_pi(s,a)]``
  (the bootstrap ``V_Q(s_n)`` replaced by the MC ground truth ``v_pi(s_n)``, measured from the
  simulator state stored at step n of the window)
* approximation error  ``E_approx(G^n)     = E_mu[G^n_{pi,Q;tau~}  - q_pi(s,a)]``
  (``tau~`` a fresh trajectory of the current pi from the restored (s, a), bootstrapped with Q)
* residual             ``E_residual = E - E_offpolicy - E_approx`` (exact by construction).

With a model ``state_bonus`` (soft RL), every reward ``r_k`` above with ``k >= 1`` is
``r_k + b(s_k)`` on the stored window, on tau~ and in the MC ground truth alike.

``n`` is the agent's *effective* n: ``min(n, steps to the episode end)``, exactly the target the
agent would use (a window that hits a time limit bootstraps from that episode's final state).  The
analysis only draws windows that the write head does not cut (every sample has at least the
longest analysed window written after it), so fresh samples are not silently given a short n.

Policy age buckets (paper Eq. 4): ``E^p`` is the mean over the samples whose age falls in bucket p.
``n*(p) = argmin_n |E^p(G^n)|`` (paper Eq. 5) over ``n = 1..N``.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from anstep_jax import buffer as buffer_lib
from anstep_jax import targets as targets_lib
from anstep_jax.analysis.groundtruth import AnalysisModel, mc_q_batch, mean_and_se, rollout

Array = jax.Array
TERMS = ("total", "offpolicy", "approx", "residual")


def default_grid(n_max: int) -> tuple[int, ...]:
    """A roughly log-spaced grid of n in ``[1, n_max]`` for the expensive off-policy term."""
    grid = {1, n_max}
    v = 1.0
    while v < n_max:
        grid.add(int(round(v)))
        v *= 2 ** 0.5
    return tuple(sorted(g for g in grid if 1 <= g <= n_max))


def analysis_windows(buf: buffer_lib.BufferState, key: Array, batch_size: int, window: int,
                     update_count: Array) -> buffer_lib.Window:
    """Uniform sample of ``batch_size`` windows of ``window`` steps that the write head does not
    cut: start slots range over the written slots with at least ``window`` written steps from
    them on (so ages below about ``window * updates_per_iter`` are not represented).  Same fields
    and masks as :func:`anstep_jax.buffer.sample` (``n = max_n``)."""
    key_lane, key_age = jax.random.split(key)
    lane = jax.random.randint(key_lane, (batch_size,), 0, buf.num_lanes)
    usable = jnp.maximum(buf.size - window + 1, 1)
    age_index = jax.random.randint(key_age, (batch_size,), 0, usable)
    oldest = (buf.pos - buf.size) % buf.capacity
    start = (oldest + age_index) % buf.capacity
    offsets = jnp.arange(window, dtype=jnp.int32)
    slot = (start[:, None] + offsets[None, :]) % buf.capacity
    lane_b = lane[:, None]

    def field(name):
        return buf.data[name][lane_b, slot].astype(jnp.float32)

    reward, terminated, truncated = field("reward"), field("terminated"), field("truncated")
    ended = jnp.maximum(terminated, truncated)
    ended_before = (jnp.cumsum(ended, axis=1) - ended) > 0
    behind_head = offsets[None, :] < (buf.size - age_index)[:, None]
    valid = behind_head & ~ended_before
    max_n = jnp.sum(valid, axis=1).astype(jnp.int32)
    policy_age = (jnp.asarray(update_count, jnp.int32) - buf.insert_step[lane, start]).astype(jnp.int32)
    return buffer_lib.Window(lane=lane, slot=slot, reward=reward, terminated=terminated,
                             truncated=truncated, valid=valid, max_n=max_n,
                             policy_age=policy_age, n=max_n)


def all_n_returns(rewards: Array, discounts: Array, max_n: Array, boot_values: Array) -> Array:
    """``G^n`` (paper Eq. 1) for every ``n = 1..T`` at once, ``[B, T]`` (column ``n - 1``).

    ``boot_values[b, k]`` is the bootstrap value of the state after window step k; each n is
    clipped to ``max_n`` like the agents do.  Uses :func:`anstep_jax.targets.nstep_return`, the
    agents' own kernel.
    """
    window = rewards.shape[1]

    def one(n):
        n_eff = targets_lib.clip_n(jnp.full(max_n.shape, n, jnp.int32), max_n)
        boot = jnp.take_along_axis(boot_values, (n_eff - 1)[:, None], axis=1)[:, 0]
        return targets_lib.nstep_return(rewards, discounts, n_eff, boot)

    return jax.vmap(one, out_axes=1)(jnp.arange(1, window + 1, dtype=jnp.int32))


def fresh_trajectory_returns(rewards: Array, alive: Array, values: Array, gamma: float,
                             n_eff: Array) -> Array:
    """``G^n_{pi,Q;tau~}`` from one recorded fresh rollout: ``sum_{k<n} gamma^k r~_k +
    gamma^n alive_n V_Q(s~_n)`` for each ``n_eff`` ([G] ints, 1 <= n <= len(rewards))."""
    powers = gamma ** jnp.arange(rewards.shape[0] + 1, dtype=jnp.float32)
    prefix = jnp.concatenate([jnp.zeros((1,)), jnp.cumsum(rewards * powers[:-1])])
    return prefix[n_eff] + powers[n_eff] * alive[n_eff] * values[n_eff]


@partial(jax.jit, static_argnames=("model", "batch_size", "window", "grid", "h", "k",
                                   "state_field", "next_state_field", "sample_chunk"))
def error_terms(model: AnalysisModel, params, buf: buffer_lib.BufferState, update_count: Array,
                key: Array, *, batch_size: int, window: int, grid: tuple[int, ...], h: int, k: int,
                state_field: str = "env_state", next_state_field: str = "next_env_state",
                sample_chunk: int | None = None) -> dict[str, Array]:
    """Per-sample errors of paper Sec. 4.1 for ``batch_size`` replayed samples.

    Args:
      model: the agent/simulator interface.
      params: the current agent parameters (pi and Q).
      buf: the replay buffer; transitions must carry ``state_field`` (the state before the step)
        and ``next_state_field`` (the true next state before any auto-reset).
      update_count: the learner's update counter now (policy age = this - insert step).
      window: N, the largest n analysed (total error for every n in 1..N).
      grid: the n values of the full decomposition (each needs an MC ground truth at s_n).
      h: MC horizon (:func:`anstep_jax.analysis.groundtruth.horizon`), k: rollouts per estimate.
      sample_chunk: the Monte Carlo rollouts run for this many samples at a time (``lax.map`` of a
        vmap: the same numbers as all at once, in bounded memory; ``None``: all at once).  The
        fresh-trajectory values alone hold ``batch * k * window`` network evaluations: 8.4M for
        the full SAC setting, ~100 GB of activations at 256 hidden units.

    Returns a dict of arrays: ``age`` [B], ``max_n`` [B], ``q`` / ``q_se`` [B] (MC ground truth of
    q_pi(s, a) and its standard error), ``total_all`` [B, N] (``G^n - q`` for n = 1..N), and over the
    grid [B, G]: ``total``, ``offpolicy``, ``approx``, ``residual``, ``n_eff``, ``v_se`` (standard
    error of the MC ``v_pi(s_n)``), ``approx_se`` (MC standard error of the fresh-trajectory mean).
    """
    if h < window:
        raise ValueError(f"MC horizon {h} must be >= the analysed window {window}")
    if max(grid) > window:
        raise ValueError(f"grid {grid} exceeds window {window}")
    k_win, k_q, k_v, k_off = jax.random.split(key, 4)
    win = analysis_windows(buf, k_win, batch_size, window, update_count)
    s0 = buffer_lib.gather(buf, win, state_field, 0)
    a0 = buffer_lib.gather(buf, win, "action", 0)
    discounts = buffer_lib.discounts(win, model.gamma)
    reward_w = win.reward
    if model.state_bonus is not None:
        # Soft returns: the bonus of every window state after the first (paper Eq. 1 in the
        # soft setting; the MC ground truth pays the same bonus, see AnalysisModel.state_bonus).
        obs_w = buffer_lib.gather_window(buf, win, "obs")  # [B, T, ...]
        b_keys = jax.random.split(jax.random.fold_in(k_v, 1), batch_size * window).reshape(
            batch_size, window, -1)
        bonus = jax.vmap(jax.vmap(lambda kk, o: model.state_bonus(params, kk, o)))(b_keys, obs_w)
        reward_w = win.reward + jnp.where(jnp.arange(window)[None, :] > 0, bonus, 0.0)
    grid_arr = jnp.asarray(grid, jnp.int32)
    n_eff = targets_lib.clip_n(jnp.broadcast_to(grid_arr[None, :], (batch_size, len(grid))),
                               win.max_n[:, None])  # [B, G]

    # Ground truth q_pi(s, a) and the fresh trajectories tau~ from the same K rollouts.
    def per_sample(key, state, action, n_b):
        def one(kk):
            ret, rew, alive, vals = rollout(model, params, kk, state, action, h, record=window)
            return ret, fresh_trajectory_returns(rew, alive, vals, model.gamma, n_b)

        rets, fresh = jax.vmap(one)(jax.random.split(key, k))
        q, q_se = mean_and_se(rets)
        g_fresh, g_fresh_se = mean_and_se(fresh)
        return q, q_se, g_fresh, g_fresh_se

    chunk = batch_size if sample_chunk is None else max(1, min(int(sample_chunk), batch_size))
    q, q_se, g_fresh, g_fresh_se = jax.lax.map(
        lambda args: per_sample(*args), (jax.random.split(k_q, batch_size), s0, a0, n_eff),
        batch_size=chunk)

    # G^n on the stored behaviour trajectory, bootstrapped with the learned V_Q.
    next_obs_w = buffer_lib.gather_window(buf, win, "next_obs")  # [B, T, ...]
    v_keys = jax.random.split(k_v, batch_size * window).reshape(batch_size, window, -1)
    boot_q = jax.vmap(jax.vmap(lambda kk, o: model.value(params, kk, o)))(v_keys, next_obs_w)
    g_all = all_n_returns(reward_w, discounts, win.max_n, boot_q)  # [B, N]
    total_all = g_all - q[:, None]
    total = jnp.take_along_axis(g_all, n_eff - 1, axis=1)

    # G^n_{pi, q_pi; tau}: bootstrap with the MC ground truth v_pi(s_n), s_n restored from replay.
    def off_for(args):
        col, key = args
        n_col = n_eff[:, col]
        s_n = buffer_lib.gather(buf, win, next_state_field, n_col - 1)
        v, v_se = mc_q_batch(model, params, key, s_n, None, h, k, sample_chunk=chunk)
        g = targets_lib.nstep_return(reward_w, discounts, n_col, v)
        return g, v_se

    g_off, v_se = jax.lax.map(off_for, (jnp.arange(len(grid)), jax.random.split(k_off, len(grid))))
    g_off, v_se = g_off.T, v_se.T  # [B, G]
    offpolicy = g_off - q[:, None]
    approx = g_fresh - q[:, None]
    return dict(
        age=win.policy_age, max_n=win.max_n, q=q, q_se=q_se, total_all=total_all,
        total=total - q[:, None], offpolicy=offpolicy, approx=approx,
        residual=(total - q[:, None]) - offpolicy - approx, n_eff=n_eff, v_se=v_se,
        approx_se=g_fresh_se,
    )


# ------------------------------------------------------------------------------ bucket statistics
def age_edges(ages, num_buckets: int) -> np.ndarray:
    """``num_buckets + 1`` equal-width bucket edges over ``[min(age), max(age)]``."""
    ages = np.asarray(ages, np.float64)
    lo, hi = float(ages.min()), float(ages.max())
    if hi <= lo:
        hi = lo + 1.0
    return np.linspace(lo, hi + 1e-9, num_buckets + 1)


def bucket_stats(ages, values, edges) -> dict[str, np.ndarray]:
    """Mean, standard error (across samples) and count of ``values`` [B, ...] per age bucket.

    This is paper Eq. 4: ``E^p = E_{mu_p}[...]`` with ``mu_p`` the data of bucket p.  Empty
    buckets give NaN.
    """
    ages = np.asarray(ages, np.float64)
    values = np.asarray(values, np.float64)
    nb = len(edges) - 1
    idx = np.clip(np.searchsorted(edges, ages, side="right") - 1, 0, nb - 1)
    shape = (nb,) + values.shape[1:]
    mean, se = np.full(shape, np.nan), np.full(shape, np.nan)
    count = np.zeros(nb, np.int64)
    age_mean = np.full(nb, np.nan)
    for b in range(nb):
        m = idx == b
        count[b] = int(m.sum())
        if count[b] == 0:
            continue
        age_mean[b] = ages[m].mean()
        mean[b] = values[m].mean(axis=0)
        se[b] = values[m].std(axis=0, ddof=1) / np.sqrt(count[b]) if count[b] > 1 else 0.0
    return dict(mean=mean, se=se, count=count, age=age_mean)


def decompose(terms: dict, edges) -> dict[str, dict[str, np.ndarray]]:
    """Bucketed means of the four quantities (paper Sec. 4.1) and of the total for every n."""
    out = {name: bucket_stats(terms["age"], terms[name], edges) for name in TERMS}
    out["total_all"] = bucket_stats(terms["age"], terms["total_all"], edges)
    return out


def n_star(total_all_mean) -> np.ndarray:
    """``n*(p) = argmin_n |E^p(G^n)|`` (paper Eq. 5), n = column + 1; NaN rows give NaN."""
    m = np.abs(np.asarray(total_all_mean, np.float64))
    out = np.full(m.shape[0], np.nan)
    ok = np.all(np.isfinite(m), axis=1)
    out[ok] = np.argmin(m[ok], axis=1) + 1
    return out


# ------------------------------------------------------------------------------ Fig. 2
@partial(jax.jit, static_argnames=("model", "batch_size"))
def policy_divergence(model: AnalysisModel, params, buf: buffer_lib.BufferState, update_count: Array,
                      key: Array, *, batch_size: int) -> dict[str, Array]:
    """Per-sample policy age and ``|log pi(a|s) - log mu(a|s)|`` (paper Fig. 2) for replayed
    samples drawn uniformly from the buffer; ``log mu`` is the stored ``log_mu``."""
    win = buffer_lib.sample(buf, key, batch_size, 1, update_count)
    obs = buffer_lib.gather(buf, win, "obs")
    action = buffer_lib.gather(buf, win, "action")
    log_mu = buffer_lib.gather(buf, win, "log_mu")
    log_pi = jax.vmap(lambda o, a: model.log_pi(params, o, a))(obs, action)
    return dict(age=win.policy_age, abs_log_ratio=jnp.abs(log_pi - log_mu), log_pi=log_pi,
                log_mu=log_mu)
