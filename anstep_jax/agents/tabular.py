"""Tabular Q-learning with replay on discretised gymnax Pendulum-v1 (the paper's tabular setting).

Paper Sec. 4.2 verifies the error decomposition with "tabular Q-Learning ... with replay buffer
... and discretization to deal with continuous observation space and action space".  Here:

* the state is the pendulum's angle ``theta = atan2(sin, cos)`` in ``[-pi, pi)`` and its velocity
  ``theta_dot`` in ``[-8, 8]``, each cut into equal bins (``angle_bins * velocity_bins`` states);
* the action is one of ``num_actions`` torques evenly spaced over ``[-2, 2]``;
* the behaviour policy mu is epsilon-greedy on the current table (constant ``epsilon`` by
  default), and the target policy pi is ``target_epsilon``-greedy on the current table.  With the
  default ``target_epsilon == epsilon`` the behaviour policy *is* an older version of the target
  policy, as the paper assumes (Sec. 4.1, "mu is an older version of the target policy pi"), and
  ``|log pi - log mu|`` (paper Fig. 2) is finite.  ``target_epsilon = 0`` gives the max of plain
  Q-learning.
* one learner *update* is one minibatch of tabular updates ``Q(s,a) += alpha (G - Q(s,a))``
  (paper Sec. 3; duplicates of one (s, a) in a minibatch are averaged), so the update counter is
  the policy-age clock (paper Sec. 5) that the buffer stamps on every transition.
* targets (paper Eq. 1 with the adaptive n of Eq. 7, or Retrace) come from
  :mod:`anstep_jax.targets`; the bootstrap is ``V(s_n) = sum_a pi(a|s_n) Q(s_n, a)``.

Every transition also stores the gymnax state before the step (``env_state``) and after it, before
any auto-reset (``next_env_state``), so :mod:`anstep_jax.analysis` can restore the simulator at any
slot of a window and measure the ground truth ``q_pi`` by Monte Carlo.

Time limit: Pendulum never terminates; its 200-step limit is a truncation (bootstrap from the
final state), so the table estimates the infinite-horizon discounted value.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from anstep_jax import buffer as buffer_lib
from anstep_jax.agents.common import (
    DISCRETE_UPDATE_METRICS,
    TargetParams,
    Trainer,
    chunk_metrics,
    discrete_retrace,
    discrete_update_metrics,
    epsilon_greedy_act,
    epsilon_greedy_probs,
    learn_if,
    linear_schedule,
    n_distribution,
    scan_iterations,
    tree_select,
    validate_replay,
)
from anstep_jax.config import ConfigError, RunConfig, _f

MAX_SPEED = 8.0
MAX_TORQUE = 2.0


@dataclass(frozen=True)
class TabularConfig(RunConfig):
    env: str = _f("Pendulum-v1", "gymnax env id (only Pendulum-v1 is discretised)",
                  choices=("Pendulum-v1",))
    angle_bins: int = _f(21, "bins of the pendulum angle theta in [-pi, pi)")
    velocity_bins: int = _f(21, "bins of the angular velocity in [-8, 8]")
    num_actions: int = _f(5, "discrete torques evenly spaced over [-2, 2]")
    n_max: int = _f(32, "largest n of the adaptive target (paper Eq. 7)")
    decay: float = _f(0.5, "adaptive decay d (see --decay-unit)")
    decay_unit: str = _f("buffer", "unit of --decay: learner updates, or a fraction of the "
                         "buffer's age span", choices=("updates", "buffer"))
    gamma: float = _f(0.98, "discount factor")
    num_envs: int = _f(4, "parallel environments per seed")
    buffer_size: int = _f(40_000, "replay capacity in transitions (all lanes together)")
    batch_size: int = _f(64, "tabular updates per learner update (one minibatch)")
    alpha: float = _f(0.1, "tabular learning rate: Q += alpha (G - Q)")
    q_init: float = _f(0.0, "initial table value (0 is optimistic: Pendulum rewards are <= 0)")
    updates_per_iter: int = _f(1, "learner updates per iteration (one iteration = one step of all envs)")
    learning_starts: int = _f(1_000, "environment steps before the first update")
    epsilon_start: float = _f(0.1, "behaviour epsilon at the start")
    epsilon_end: float = _f(0.1, "behaviour epsilon at the end of --epsilon-fraction")
    epsilon_fraction: float = _f(0.5, "fraction of --steps over which epsilon decays linearly")
    target_epsilon: float = _f(0.1, "epsilon of the target policy pi (bootstrap, Retrace, analysis)")
    eval_epsilon: float = _f(0.0, "epsilon of the evaluation policy")
    eval_every: int = _f(10_000, "environment steps between greedy evaluations")
    steps: int = _f(200_000, "environment steps per seed")

    @property
    def num_states(self) -> int:
        return self.angle_bins * self.velocity_bins

    def validate(self) -> None:
        super().validate()
        if self.env != "Pendulum-v1":
            raise ConfigError(f"the tabular agent discretises Pendulum-v1 only, got --env {self.env!r}")
        for name in ("angle_bins", "velocity_bins", "batch_size", "updates_per_iter"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.num_actions < 2:
            raise ConfigError(f"--num-actions must be >= 2, got {self.num_actions}")
        validate_replay(self)
        if not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"--alpha must be in (0, 1], got {self.alpha}")
        if self.learning_starts < 0:
            raise ConfigError("--learning-starts must be >= 0")
        for name in ("epsilon_start", "epsilon_end", "eval_epsilon", "target_epsilon", "epsilon_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"--{name.replace('_', '-')} must be in [0, 1], got {v}")


@struct.dataclass
class TabularState:
    q: jax.Array  # [num_states, num_actions]
    buffer: buffer_lib.BufferState
    env_state: object  # gymnax Pendulum EnvState, batched over envs
    obs: jax.Array
    key: jax.Array
    update_count: jax.Array  # learner updates so far (the policy-age clock)
    env_steps: jax.Array
    episode_return: jax.Array


# ---------------------------------------------------------------------------------- pure helpers
def torques(num_actions: int) -> jax.Array:
    """The discrete action set: ``num_actions`` torques evenly spaced over [-2, 2]."""
    return jnp.linspace(-MAX_TORQUE, MAX_TORQUE, num_actions)


def state_index(obs: jax.Array, angle_bins: int, velocity_bins: int) -> jax.Array:
    """Table row of observations ``obs[..., 3] = (cos theta, sin theta, theta_dot)``."""
    theta = jnp.arctan2(obs[..., 1], obs[..., 0])  # [-pi, pi]
    a = jnp.floor((theta + jnp.pi) / (2 * jnp.pi) * angle_bins).astype(jnp.int32)
    v = jnp.floor((obs[..., 2] + MAX_SPEED) / (2 * MAX_SPEED) * velocity_bins).astype(jnp.int32)
    a = jnp.clip(a, 0, angle_bins - 1)
    v = jnp.clip(v, 0, velocity_bins - 1)
    return a * velocity_bins + v


def table_update(q: jax.Array, s: jax.Array, a: jax.Array, g: jax.Array, alpha) -> jax.Array:
    """One minibatch of tabular updates ``Q(s,a) += alpha (G - Q(s,a))`` (paper Sec. 3).

    Samples hitting the same (s, a) are averaged, so a minibatch moves each entry at most alpha
    of the way to its mean target.
    """
    err = g - q[s, a]
    total = jnp.zeros_like(q).at[s, a].add(err)
    count = jnp.zeros_like(q).at[s, a].add(1.0)
    return q + alpha * total / jnp.maximum(count, 1.0)


@dataclass(frozen=True)
class PendulumTable:
    """The discretisation and the policies of one config, as pure functions of the table ``q``."""

    config: TabularConfig

    def index(self, obs):
        return state_index(obs, self.config.angle_bins, self.config.velocity_bins)

    def q_values(self, q, obs):
        """[..., A] table row of ``obs``."""
        return q[self.index(obs)]

    def pi_probs(self, q, obs):
        """Target policy pi(.|s): ``target_epsilon``-greedy on the current table."""
        return epsilon_greedy_probs(self.q_values(q, obs), self.config.target_epsilon)

    def value(self, q, obs):
        """``V(s) = E_{a ~ pi(s)} Q(s, a)`` (the bootstrap of paper Eq. 1)."""
        return jnp.sum(self.pi_probs(q, obs) * self.q_values(q, obs), axis=-1)

    def torque(self, action):
        return torques(self.config.num_actions)[action]


def _gymnax_pendulum():
    import gymnax

    return gymnax.make("Pendulum-v1")


def make_sim_step(config: TabularConfig):
    """``step(key, state, action_index) -> (obs, next_state, reward)``: the raw Pendulum dynamics,
    no time limit and no reset (what ground-truth rollouts follow)."""
    env, params = _gymnax_pendulum()
    table = PendulumTable(config)

    def step(key, state, action):
        obs, nxt, reward, _, _ = env.step_env(key, state, table.torque(action), params)
        return obs, nxt, jnp.asarray(reward, jnp.float32)

    return step


# ---------------------------------------------------------------------------------- trainer
def make_trainer(config: TabularConfig, window: int | None = None) -> Trainer:
    """Build the tabular trainer.  ``window`` (default ``config.window``) lets several variants
    with different n share one compiled program (the largest n sets it)."""
    config.validate()
    env, params = _gymnax_pendulum()
    table = PendulumTable(config)
    window = int(window or config.window)
    num_envs, num_actions = config.num_envs, config.num_actions
    per_lane = config.buffer_size // num_envs
    iters_per_chunk = config.iters_per_eval
    learning_start_iter = config.learning_starts // num_envs
    max_steps = int(params.max_steps_in_episode)
    epsilon_at = linear_schedule(config.epsilon_start, config.epsilon_end,
                                 config.epsilon_fraction * config.steps)
    is_retrace = config.target == "retrace"

    def env_step(key, state, action):
        """Auto-resetting step; also returns the true next state and observation."""
        k_step, k_reset = jax.random.split(key)
        obs_next, nxt, reward, done, _ = env.step_env(k_step, state, table.torque(action), params)
        truncated = nxt.time >= max_steps
        obs_re, st_re = env.reset_env(k_reset, params)
        new_state = tree_select(truncated, st_re, nxt)
        new_obs = jnp.where(truncated, obs_re, obs_next)
        return new_state, new_obs, obs_next, nxt, jnp.asarray(reward, jnp.float32), truncated

    def init(key, variant: TargetParams) -> TabularState:
        del variant
        key, k_env = jax.random.split(key)
        obs, env_state = jax.vmap(lambda k: env.reset_env(k, params))(jax.random.split(k_env, num_envs))
        one_state = jax.tree.map(lambda x: x[0], env_state)
        example = dict(
            obs=jnp.zeros((3,), jnp.float32),
            next_obs=jnp.zeros((3,), jnp.float32),
            action=jnp.int32(0),
            reward=jnp.float32(0),
            terminated=jnp.bool_(False),
            truncated=jnp.bool_(False),
            log_mu=jnp.float32(0),
            env_state=one_state,
            next_env_state=one_state,
        )
        return TabularState(
            q=jnp.full((config.num_states, num_actions), config.q_init, jnp.float32),
            buffer=buffer_lib.init(example, num_envs, per_lane),
            env_state=env_state,
            obs=obs,
            key=key,
            update_count=jnp.int32(0),
            env_steps=jnp.int32(0),
            episode_return=jnp.zeros(num_envs),
        )

    # ------------------------------------------------------------------------------ targets
    def nstep_target(q, buf, win):
        boot_obs = buffer_lib.gather_bootstrap(buf, win, "next_obs")
        v = table.value(q, boot_obs)
        return buffer_lib.nstep_target(buf, win, config.gamma, v), win.n.astype(jnp.float32)

    def retrace_target(q, buf, win):
        obs_w = buffer_lib.gather_window(buf, win, "obs")
        boot_obs = buffer_lib.gather_bootstrap(buf, win, "next_obs")
        q_w = table.q_values(q, obs_w)  # [B, T, A]
        pi_w = epsilon_greedy_probs(q_w, config.target_epsilon)
        return discrete_retrace(q_w, pi_w, table.value(q, boot_obs), buf, win, config.gamma,
                                config.retrace_lambda)

    compute_target = retrace_target if is_retrace else nstep_target

    def update(state: TabularState, variant: TargetParams, key):
        buf = state.buffer
        win = buffer_lib.sample(buf, key, config.batch_size, window, state.update_count,
                                n_max=variant.n_max, decay=variant.decay)
        s0 = table.index(buffer_lib.gather(buf, win, "obs"))
        a0 = buffer_lib.gather(buf, win, "action")
        g, trace_reach = compute_target(state.q, buf, win)
        q_before = state.q[s0, a0]
        q = table_update(state.q, s0, a0, g, config.alpha)
        state = state.replace(q=q, update_count=state.update_count + 1)
        loss = jnp.mean(0.5 * (g - q_before) ** 2)
        return state, discrete_update_metrics(loss, q_before, win, trace_reach)

    zero_update_metrics = {k: jnp.float32(0) for k in DISCRETE_UPDATE_METRICS}

    def iteration(state: TabularState, variant: TargetParams, it):
        key, k_act, k_explore, k_env, k_upd = jax.random.split(state.key, 5)
        eps = epsilon_at(it * num_envs)
        qs = table.q_values(state.q, state.obs)
        action, log_mu = epsilon_greedy_act(k_act, k_explore, qs, eps)
        new_state, new_obs, final_obs, nxt, reward, truncated = jax.vmap(env_step)(
            jax.random.split(k_env, num_envs), state.env_state, action)
        transition = dict(
            obs=state.obs, next_obs=final_obs, action=action, reward=reward,
            terminated=jnp.zeros_like(truncated), truncated=truncated, log_mu=log_mu,
            env_state=state.env_state, next_env_state=nxt,
        )
        buf = buffer_lib.add(state.buffer, transition, state.update_count)
        ended = truncated.astype(jnp.float32)
        ep_ret = state.episode_return + reward
        state = state.replace(buffer=buf, env_state=new_state, obs=new_obs, key=key,
                              env_steps=state.env_steps + num_envs,
                              episode_return=ep_ret * (1.0 - ended))

        state, m = learn_if(it >= learning_start_iter, update, state, variant, k_upd,
                            config.updates_per_iter, zero_update_metrics)
        m = dict(m, learning=(it >= learning_start_iter).astype(jnp.float32),
                 episodes=jnp.sum(ended), episode_return_sum=jnp.sum(ended * ep_ret))
        return state, m

    def evaluate(q, key):
        """Mean undiscounted return of ``eval_episodes`` full episodes of the greedy policy."""
        k_reset, k_run = jax.random.split(key)
        obs, st = jax.vmap(lambda k: env.reset_env(k, params))(
            jax.random.split(k_reset, config.eval_episodes))

        def body(carry, k):
            obs, st, ret = carry
            k1, k2, k3 = jax.random.split(k, 3)
            qs = table.q_values(q, obs)
            a = epsilon_greedy_act(k1, k2, qs, config.eval_epsilon)[0]
            obs, st, r, _, _ = jax.vmap(lambda kk, s, u: env.step_env(kk, s, u, params))(
                jax.random.split(k3, obs.shape[0]), st, table.torque(a))
            return (obs, st, ret + r), None

        (_, _, ret), _ = jax.lax.scan(body, (obs, st, jnp.zeros(config.eval_episodes)),
                                      jax.random.split(k_run, max_steps))
        return jnp.mean(ret)

    def run_chunk(state: TabularState, variant: TargetParams, chunk):
        state, m = scan_iterations(iteration, state, variant, chunk, iters_per_chunk)
        key, k_eval = jax.random.split(state.key)
        state = state.replace(key=key)
        return state, chunk_metrics(m, env_steps=state.env_steps, updates=state.update_count,
                                    eval_return=evaluate(state.q, k_eval),
                                    finite_of=(state.q, m["loss"], m["q_mean"]),
                                    **n_distribution(state.buffer, jax.random.fold_in(k_eval, 1),
                                                     window, state.update_count, variant))

    return Trainer.of(config, init, run_chunk, window, learning_start_iter)


def make_train(config: TabularConfig):
    """``train(key) -> (final_state, metrics[num_chunks])``; vmap it over keys for seeds."""
    return make_trainer(config).train
