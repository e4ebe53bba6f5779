"""Pieces every agent shares: the target variant (data, not code), the trainer protocol, helpers."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from anstep_jax import buffer as buffer_lib
from anstep_jax import targets as targets_lib
from anstep_jax.config import RunConfig


@struct.dataclass
class TargetParams:
    """Which n each sample uses, as *data*: one compiled program serves every variant.

    ``n = min(adaptive_n(policy_age, n_max, decay), steps to the episode end / write head)``.
    A fixed n is ``n_max = n, decay = inf``; Retrace uses ``n_max = trace_length, decay = inf``.
    ``decay`` is in learner updates.  ``soft_nstep`` (SAC's n-step and adaptive targets only) is
    1.0 or 0.0 per row where the rows of one program differ in ``--soft-nstep``, so soft and plain
    rows share it; ``None`` (no leaf) leaves it to the config, for every row alike.
    """

    n_max: jax.Array  # int32 scalar
    decay: jax.Array  # float32 scalar, learner updates; inf for a fixed n
    soft_nstep: jax.Array | None = None  # float32 scalar 0/1, or None: the config's soft_nstep


# The --compact-replay flag of every replay agent (anstep_jax.buffer, "Compact replay").
COMPACT_REPLAY_HELP = ("keep no per-step next_obs in replay: derive it from the next step's obs, a "
                       "per-lane ring of final observations at time-limit truncations and each "
                       "lane's newest next observation (halves the observations replay holds; the "
                       "same targets: anstep_jax.buffer)")


# The --reset-every flag of the agents that step gymnax or brax envs (make_env(..., reset_pool=True)).
RESET_EVERY_HELP = ("0 computes a fresh reset inside every env step (under vmap, for every env and "
                    "every step); K > 0 draws each env's next initial state at the start of each "
                    "chunk and every K iterations instead, so the reset runs on 1/K of the steps "
                    "(an env whose episodes end twice within K steps starts the second from the "
                    "same state as the first)")


def refresh_env_starts(env, num_envs: int):
    """``between(state) -> state`` for :func:`scan_iterations`: each of the ``num_envs`` envs of
    ``state.env_state`` draws the next episode's start where its last one was used
    (``Env.refresh_starts``), with a key split from ``state.key``."""
    def between(state):
        key, k = jax.random.split(state.key)
        env_state = jax.vmap(env.refresh_starts)(jax.random.split(k, num_envs), state.env_state)
        return state.replace(key=key, env_state=env_state)

    return between


def validate_replay(config) -> None:
    """Checks every replay agent shares: the buffer holds a window per lane, the batch fits."""
    from anstep_jax.config import ConfigError

    if config.buffer_size < config.num_envs:
        raise ConfigError(f"--buffer-size ({config.buffer_size}) must be >= --num-envs ({config.num_envs})")
    per_lane = config.buffer_size // config.num_envs
    if per_lane < config.window:
        raise ConfigError(
            f"the buffer holds {per_lane} steps per env lane, fewer than one window of "
            f"{config.window} steps: raise --buffer-size or lower n / n-max / trace-length"
        )
    if config.batch_size < 1:
        raise ConfigError(f"--batch-size must be >= 1, got {config.batch_size}")
    if config.batch_size > config.buffer_size:
        raise ConfigError(f"--batch-size ({config.batch_size}) exceeds --buffer-size ({config.buffer_size})")
    if config.updates_per_iter < 1:
        raise ConfigError(f"--updates-per-iter must be >= 1, got {config.updates_per_iter}")


def decay_in_updates(config: RunConfig, buffer_size: int, updates_per_iter: int) -> float:
    """``--decay`` converted to learner updates (see :mod:`anstep_jax.config` on units)."""
    if config.decay_unit == "updates":
        return float(config.decay)
    span_updates = (buffer_size / config.num_envs) * updates_per_iter
    return float(config.decay) * span_updates


def target_params(config: RunConfig, buffer_size: int, updates_per_iter: int) -> TargetParams:
    """The variant a config asks for."""
    if config.target == "adaptive":
        n_max, decay = config.n_max, decay_in_updates(config, buffer_size, updates_per_iter)
    elif config.target == "nstep":
        n_max, decay = config.n, math.inf
    else:
        n_max, decay = config.trace_length, math.inf
    return TargetParams(n_max=jnp.int32(n_max), decay=jnp.float32(decay))


def stack_variants(variants: list[TargetParams]) -> TargetParams:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *variants)


@dataclass(frozen=True)
class Trainer:
    """A compiled-once training run, split into chunks between evaluations.

    ``init(key, variant) -> state`` and ``run_chunk(state, variant, chunk) -> (state, metrics)``
    are pure and vmappable over ``(key, variant)``; ``chunk`` (the chunk index) is the same for
    every seed and stays unbatched.  ``metrics`` is a dict of scalars per seed.
    """

    config: Any
    init: Callable[[jax.Array, TargetParams], Any]
    run_chunk: Callable[[Any, TargetParams, jax.Array], tuple[Any, dict]]
    num_chunks: int
    steps_per_chunk: int
    variant: TargetParams
    window: int
    learning_start_iter: int = 0  # the first iteration that runs learner updates

    def train(self, key: jax.Array, variant: TargetParams | None = None):
        """The whole run as one scan (PureJaxRL style): ``jax.jit(jax.vmap(train))(keys)``."""
        variant = self.variant if variant is None else variant
        state = self.init(key, variant)

        def body(state, chunk):
            return self.run_chunk(state, variant, chunk)

        return jax.lax.scan(body, state, jnp.arange(self.num_chunks))

    @classmethod
    def of(cls, config, init, run_chunk, window: int, learning_start_iter: int = 0) -> Trainer:
        """The trainer of a replay agent's ``config``: ``config.num_evals`` chunks of
        ``config.iters_per_eval`` iterations of ``config.num_envs`` env steps, and the target
        variant the config names."""
        return cls(config=config, init=init, run_chunk=run_chunk, num_chunks=config.num_evals,
                   steps_per_chunk=config.iters_per_eval * config.num_envs,
                   variant=target_params(config, config.buffer_size, config.updates_per_iter),
                   window=window, learning_start_iter=int(learning_start_iter))


def scan_iterations(iteration, state, variant: TargetParams, chunk, iters_per_chunk: int,
                    every: int = 0, between=None):
    """Run ``iters_per_chunk`` iterations of chunk ``chunk`` as one scan; ``iteration(state,
    variant, it) -> (state, per_iteration_metrics)`` with ``it`` the global, unbatched index.

    ``every = K > 0``: ``between(state) -> state`` also runs before the chunk's first iteration
    and then before every K-th one (a shorter last block when K does not divide the chunk), as a
    scan over blocks of K iterations: no conditional, so on a GPU no per-iteration host round trip
    for a predicate (what a ``lax.cond`` on ``it % K`` would cost)."""
    its = chunk * iters_per_chunk + jnp.arange(iters_per_chunk)
    one = lambda s, it: iteration(s, variant, it)  # noqa: E731
    if every <= 0:
        return jax.lax.scan(one, state, its)
    full = iters_per_chunk // every * every

    def block(s, block_its):
        return jax.lax.scan(one, between(s), block_its)

    parts = []
    if full:
        state, ms = jax.lax.scan(block, state, its[:full].reshape(-1, every))
        parts.append(jax.tree.map(lambda m: m.reshape((full,) + m.shape[2:]), ms))
    if full < iters_per_chunk:
        state, ms = block(state, its[full:])
        parts.append(ms)
    return state, jax.tree.map(lambda *m: jnp.concatenate(m), *parts)


def when_learning(learning, learn, state, zero_metrics):
    """``learn(state) -> (state, metrics)`` when ``learning`` (an unbatched bool, so the
    ``lax.cond`` stays a real branch), else ``(state, zero_metrics)``."""
    return jax.lax.cond(learning, learn, lambda s: (s, zero_metrics), state)


def when_learning_select(learning, learn, state, zero_metrics, fields):
    """:func:`when_learning` as a select: ``learn`` always runs and the ``fields`` of the state
    it changes (e.g. ``("params", "opt_state", "update_count")``) keep its result only when
    ``learning``; every other field is passed through untouched (selecting the replay buffer
    would copy it every iteration). No conditional, so on a GPU no per-iteration host round trip
    for the predicate; the price is the updates computed and discarded before learning starts
    (``learn`` must be safe on a nearly empty buffer: its values are discarded, never used).
    The same values as :func:`when_learning` (tested bit for bit)."""
    new_state, metrics = learn(state)
    kept = {f: tree_select(learning, getattr(new_state, f), getattr(state, f)) for f in fields}
    return state.replace(**kept), tree_select(learning, metrics, zero_metrics)


LEARN_GATES = ("auto", "cond", "select")


def resolve_learn_gate(gate: str, backend: str | None = None) -> str:
    """``auto`` as the backend's better gate: ``cond`` on a CPU (the updates skipped before
    learning starts are not computed), ``select`` on an accelerator (a conditional's predicate
    would go to the host every iteration). Bit for bit the same values either way."""
    if gate != "auto":
        return gate
    return "cond" if (backend or jax.default_backend()) == "cpu" else "select"


def learn_if(learning, update, state, variant: TargetParams, key, num_updates: int, zero_metrics,
             gate: str = "cond", select_fields: tuple[str, ...] = ()):
    """``num_updates`` gradient updates (a scan of ``update(state, variant, key)``) when
    ``learning`` (an unbatched bool, so the ``lax.cond`` stays a real branch), else nothing;
    returns the state and the updates' mean metrics (``zero_metrics`` when skipped).
    ``gate``: ``"cond"`` (:func:`when_learning`), ``"select"`` (:func:`when_learning_select`
    over ``select_fields``, the state fields ``update`` changes) or ``"auto"``
    (:func:`resolve_learn_gate`: the backend's better one)."""
    gate = resolve_learn_gate(gate)

    def learn(s):
        s, m = jax.lax.scan(lambda s, k: update(s, variant, k), s, jax.random.split(key, num_updates))
        return s, jax.tree.map(jnp.mean, m)

    if gate == "select":
        if not select_fields:
            raise ValueError("gate='select' needs select_fields, the state fields update changes")
        return when_learning_select(learning, learn, state, zero_metrics, select_fields)
    if gate != "cond":
        raise ValueError(f"gate must be one of {LEARN_GATES}, got {gate!r}")
    return when_learning(learning, learn, state, zero_metrics)


N_PERCENTILES = (10, 50, 90)
N_DISTRIBUTION_COLUMNS = tuple(f"n_effective_p{q}" for q in N_PERCENTILES) + ("n_clipped_frac",)


def discrete_retrace(q_window, pi_window, v_bootstrap, buf: buffer_lib.BufferState,
                     win: buffer_lib.Window, gamma: float, lambda_: float) -> jax.Array:
    """Retrace targets (Munos et al. 2016) of a discrete-action agent's windows ``win``.

    ``q_window`` [B, T, A]: the critic's ``Q(s_k, .)`` (DQN: the target network's) at the window's
    observations; ``pi_window`` [B, T, A]: the target policy there; ``v_bootstrap`` [B]:
    ``E_pi Q`` at the bootstrap observation of step ``n - 1``.  The traces
    ``c = lambda min(1, pi/mu)`` use the stored behaviour log-probability ``log_mu``.  Returns the
    targets [B] and their reaches [B] (``targets.retrace_reach``)."""
    act_w = buffer_lib.gather_window(buf, win, "action")
    log_mu_w = buffer_lib.gather_window(buf, win, "log_mu")
    v_w = jnp.sum(pi_window * q_window, axis=-1)  # V(s_k) under pi, [B, T]
    v_next = targets_lib.next_state_values(v_w, v_bootstrap, win.n)
    q_taken = jnp.take_along_axis(q_window, act_w[..., None], axis=-1)[..., 0]
    log_pi = jnp.log(jnp.take_along_axis(pi_window, act_w[..., None], axis=-1)[..., 0] + 1e-12)
    traces = targets_lib.retrace_coefficients(log_pi, log_mu_w, lambda_)
    g = targets_lib.retrace_return(q_taken, v_next, win.reward, buffer_lib.discounts(win, gamma),
                                   traces, win.n)
    return g, targets_lib.retrace_reach(traces, win.n)


def n_distribution(buffer: buffer_lib.BufferState, key: jax.Array, window: int, update_count,
                   variant: TargetParams, num_samples: int = 1024) -> dict:
    """The distribution of the effective n a learner update would use now (docs/design.md: "report
    its distribution in metrics"): ``num_samples`` windows drawn from ``buffer`` as an update
    draws them, and of their effective n (paper Algorithm 1 with the episode end and the write
    head clipped in) the 10th, 50th and 90th percentiles, ``n_effective_p10/p50/p90``, and
    ``n_clipped_frac``, the fraction whose n of Eq. 7 the episode end or the write head cut.

    A probe only: nothing trains on it, and drawn with its own ``key`` it leaves the run's
    random numbers as they were. NaN while the buffer is empty."""
    win = buffer_lib.sample(buffer, key, num_samples, window, update_count,
                            n_max=variant.n_max, decay=variant.decay)
    chosen = targets_lib.adaptive_n(win.policy_age, variant.n_max, variant.decay)
    values = jnp.concatenate([
        jnp.percentile(win.n, jnp.asarray(N_PERCENTILES), method="nearest").astype(jnp.float32),
        jnp.mean((win.n < chosen).astype(jnp.float32))[None],
    ])
    values = jnp.where(buffer.size > 0, values, jnp.nan)
    return {name: values[i] for i, name in enumerate(N_DISTRIBUTION_COLUMNS)}


def chunk_metrics(m: dict, *, env_steps, updates, eval_return, finite_of, extra_means=(),
                  eval_env_steps=None, **extra) -> dict:
    """Per-chunk metrics from per-iteration metrics ``m`` (learning metrics averaged over the
    iterations that learned; ``train_return`` over the episodes that ended in the chunk).
    ``eval_env_steps``: the training env steps of the policy ``eval_return`` evaluated (default
    ``env_steps``, the chunk's end; SAC's lockstep evaluation measures the chunk's start)."""
    learning = m["learning"]
    denom = jnp.maximum(jnp.sum(learning), 1.0)
    episodes = jnp.sum(m["episodes"])

    def mean_learning(x):
        return jnp.sum(x * learning) / denom

    out = dict(
        env_steps=env_steps,
        updates=updates,
        eval_return=eval_return,
        eval_env_steps=env_steps if eval_env_steps is None else eval_env_steps,
        train_return=jnp.where(episodes > 0,
                               jnp.sum(m["episode_return_sum"]) / jnp.maximum(episodes, 1.0), jnp.nan),
        mean_n_effective=mean_learning(m["n_effective"]),
        mean_policy_age=mean_learning(m["policy_age"]),
        # the steps a target really uses: n, or fewer where Retrace's traces cut the window short
        mean_trace_reach=mean_learning(m["trace_reach"]),
        loss=mean_learning(m["loss"]),
        q_mean=mean_learning(m["q_mean"]),
        finite=all_finite(finite_of),
    )
    out.update({name: mean_learning(m[name]) for name in extra_means})
    out.update(extra)
    return out


def strong_types(tree):
    """Drop weak types (gymnax states hold weak-typed scalars that turn strong after one step);
    otherwise the state returned by the first chunk would compile a second chunk program."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)


def tree_select(pred: jax.Array, on_true, on_false):
    """``on_true`` where ``pred`` else ``on_false``, leaf by leaf (a select, not a branch)."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


def linear_schedule(start: float, end: float, duration: float) -> Callable[[jax.Array], jax.Array]:
    def f(t):
        frac = jnp.clip(t / jnp.maximum(duration, 1.0), 0.0, 1.0)
        return start + frac * (end - start)

    return f


# ------------------------------------------------------------------ epsilon-greedy (DQN, tabular)
def epsilon_greedy_probs(q: jax.Array, epsilon: jax.Array | float) -> jax.Array:
    """Action probabilities of epsilon-greedy over ``q`` [..., A] (ties: first argmax)."""
    num_actions = q.shape[-1]
    greedy = jax.nn.one_hot(jnp.argmax(q, axis=-1), num_actions)
    return (1.0 - epsilon) * greedy + epsilon / num_actions


def epsilon_greedy_act(k_action: jax.Array, k_explore: jax.Array, q: jax.Array,
                       epsilon: jax.Array | float) -> tuple[jax.Array, jax.Array]:
    """One epsilon-greedy action per row of ``q`` [num_envs, A] and its behaviour
    log-probability ``log mu(a|s)`` (stored for Retrace's ``c = lambda min(1, pi/mu)``).
    ``k_action`` draws the random action, ``k_explore`` whether to take it."""
    num_envs, num_actions = q.shape
    random_action = jax.random.randint(k_action, (num_envs,), 0, num_actions)
    explore = jax.random.uniform(k_explore, (num_envs,)) < epsilon
    action = jnp.where(explore, random_action, jnp.argmax(q, axis=-1)).astype(jnp.int32)
    probs = epsilon_greedy_probs(q, epsilon)
    log_mu = jnp.log(jnp.take_along_axis(probs, action[:, None], axis=-1)[:, 0])
    return action, log_mu


# The per-update metrics the discrete agents (DQN, tabular) return (zeros before learning starts).
DISCRETE_UPDATE_METRICS = ("loss", "q_mean", "n_effective", "policy_age", "trace_reach")


def discrete_update_metrics(loss, q, win: buffer_lib.Window, trace_reach) -> dict:
    """The batch means of one update: loss, Q of the sampled pairs, the effective n and policy
    age of the sampled windows (Eq. 7's inputs and output), Retrace's trace reach (1 otherwise)."""
    return dict(loss=loss, q_mean=jnp.mean(q), n_effective=jnp.mean(win.n.astype(jnp.float32)),
                policy_age=jnp.mean(win.policy_age.astype(jnp.float32)),
                trace_reach=jnp.mean(trace_reach))
