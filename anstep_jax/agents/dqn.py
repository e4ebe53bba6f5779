"""Pure-JAX DQN on gymnax with fixed-n, adaptive-n (paper Algorithm 1) and Retrace targets.

The paper's Q-learning side (Sec. 6.2).  The whole run (acting in ``num_envs`` gymnax envs with a
decaying epsilon-greedy behaviour policy, replay with policy-age stamps, variable-n targets, squared
error (Huber with ``huber=True``), optax update, periodic target copy, greedy evaluation) is one ``lax.scan`` per evaluation
chunk; ``jax.jit(jax.vmap(make_train(config)))(keys)`` trains many seeds in one program.

Targets, per sample ``i`` with effective ``n_i`` (paper Eq. 1, 7):
``G_i = sum_{k<n_i} gamma^k r_k + gamma^{n_i} (1 - terminal) Q_target(s_{n_i}, argmax_a Q(s_{n_i}, a))``
(double DQN by default).  One bootstrap evaluation per sample whatever n is.  Retrace uses the
target network's Q and an ``target_epsilon``-greedy pi over the whole window (2T + 2 evaluations).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct

from anstep_jax import buffer as buffer_lib
from anstep_jax import envs as envs_lib
from anstep_jax import networks
from anstep_jax.agents.common import (
    COMPACT_REPLAY_HELP,
    DISCRETE_UPDATE_METRICS,
    LEARN_GATES,
    RESET_EVERY_HELP,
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
    refresh_env_starts,
    resolve_learn_gate,  # noqa: F401  (dqn.resolve_learn_gate: the gate --learn-gate auto picks)
    scan_iterations,
    strong_types,
    tree_select,
    validate_replay,
)
from anstep_jax.config import ConfigError, RunConfig, _f


@dataclass(frozen=True)
class DQNConfig(RunConfig):
    env: str = _f("CartPole-v1", "gymnax env id (the five MinAtar games, CartPole-v1, Acrobot-v1, MountainCar-v0)")
    n_max: int = _f(8, "largest n of the adaptive target (paper Eq. 7)")
    decay: float = _f(0.25, "adaptive decay d (see --decay-unit)")
    decay_unit: str = _f("buffer", "unit of --decay: learner updates, or a fraction of the "
                         "buffer's age span", choices=("updates", "buffer"))
    num_envs: int = _f(10, "parallel environments per seed")
    buffer_size: int = _f(10_000, "replay capacity in transitions (all lanes together)")
    batch_size: int = _f(128, "minibatch size")
    lr: float = _f(2.5e-4, "Adam learning rate")
    updates_per_iter: int = _f(1, "gradient updates per iteration (one iteration = one step of all envs)")
    learning_starts: int = _f(10_000, "environment steps before the first update")
    target_update_every: int = _f(500, "environment steps between target-network copies")
    epsilon_start: float = _f(1.0, "initial exploration epsilon")
    epsilon_end: float = _f(0.05, "final exploration epsilon")
    epsilon_fraction: float = _f(0.5, "fraction of --steps over which epsilon decays linearly")
    eval_epsilon: float = _f(0.0, "epsilon of the evaluation policy")
    target_epsilon: float = _f(0.0, "epsilon of Retrace's target policy pi (greedy when 0)")
    network: str = _f("auto", "Q network: auto (conv for MinAtar, MLP otherwise), mlp (on flattened "
                      "observations), conv", choices=("auto", "mlp", "conv"))
    conv_impl: str = _f("xla", "how the conv network's 3x3 conv runs: xla (lax.conv), matmul (its "
                        "patches times the kernel, a batched matmul under vmap over seeds; same "
                        "parameters and outputs) or matmul_narrow (matmul with MinAtar's boolean "
                        "planes' patches kept in uint8 until the matmul reads them; same outputs, no faster on an "
                        "H200: docs/dqn.md)",
                        choices=("xla", "matmul", "matmul_narrow"))
    double: bool = _f(True, "double DQN bootstrap (online argmax, target value)")
    huber: bool = _f(False, "Huber loss instead of squared error (Huber diverged on CartPole here: docs/dqn.md)")
    max_grad_norm: float = _f(10.0, "global gradient-norm clip (0: off)")
    learn_gate: str = _f("auto", "how an iteration skips learning before --learning-starts: select "
                         "(always compute the update, keep it once learning; no GPU host round trip "
                         "per iteration), cond (a lax.cond branch: skipped updates cost nothing, the "
                         "better choice on a CPU) or auto (cond on a CPU backend, select elsewhere); "
                         "the same values either way", choices=LEARN_GATES)
    eval_every: int = _f(25_000, "environment steps between greedy evaluations")
    steps: int = _f(500_000, "environment steps per seed")
    compact_replay: bool = _f(False, COMPACT_REPLAY_HELP)
    reset_every: int = _f(0, RESET_EVERY_HELP)

    def validate(self) -> None:
        super().validate()
        envs_lib.check_env_name(self.env, discrete=True)
        validate_replay(self)
        if self.reset_every < 0:
            raise ConfigError(f"--reset-every must be >= 0, got {self.reset_every}")
        if not self.lr > 0:
            raise ConfigError(f"--lr must be > 0, got {self.lr}")
        if self.learning_starts < 0:
            raise ConfigError(f"--learning-starts must be >= 0, got {self.learning_starts}")
        if self.target_update_every < 1:
            raise ConfigError(f"--target-update-every must be >= 1, got {self.target_update_every}")
        if self.max_grad_norm < 0:
            raise ConfigError(f"--max-grad-norm must be >= 0 (0: no clipping), got {self.max_grad_norm}")
        for name in ("epsilon_start", "epsilon_end", "eval_epsilon", "target_epsilon", "epsilon_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"--{name.replace('_', '-')} must be in [0, 1], got {v}")


_METRICS = ("loss", "q_mean", "n_effective", "policy_age", "trace_reach", "learning", "episodes",
            "episode_return_sum")


@struct.dataclass
class DQNState:
    params: dict
    target_params: dict
    opt_state: optax.OptState
    buffer: buffer_lib.BufferState
    env_state: object
    obs: jax.Array
    key: jax.Array
    update_count: jax.Array  # learner updates so far (the policy-age clock)
    env_steps: jax.Array
    episode_return: jax.Array  # [num_envs] running return of the current episodes


def first_episode_return(ret, alive, st):
    """Add one env step's reward to the return of each env's first episode: ``(ret, alive)``
    after ``st`` (an ``EnvStep``); ``alive`` drops to 0 once that episode has ended."""
    ended = jnp.maximum(st.terminated, st.truncated).astype(jnp.float32)
    return ret + alive * st.reward, alive * (1.0 - ended)


def evaluate_discrete(env, policy_fn, key, num_episodes: int, max_steps: int):
    """Mean undiscounted return of the first episode in ``num_episodes`` parallel envs.

    ``policy_fn(key, obs[E, ...]) -> actions[E]``.  Episodes longer than ``max_steps`` are cut.
    """
    key_reset, key_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset)(jax.random.split(key_reset, num_episodes))

    def body(carry, key):
        obs, state, ret, alive = carry
        k_act, k_env = jax.random.split(key)
        action = policy_fn(k_act, obs)
        state, st = jax.vmap(env.step)(jax.random.split(k_env, num_episodes), state, action)
        ret, alive = first_episode_return(ret, alive, st)
        return (st.obs, state, ret, alive), None

    init = (obs, state, jnp.zeros(num_episodes), jnp.ones(num_episodes))
    (_, _, ret, _), _ = jax.lax.scan(body, init, jax.random.split(key_run, max_steps))
    return jnp.mean(ret)


def make_target(config: DQNConfig, q_values, window: int):
    """``target(params, target_params, buf, win) -> (G [B], trace reaches [B], network evaluations
    per sample)`` for ``config.target`` on windows ``win`` of ``buffer.sample``;
    ``q_values(params, obs)``.  The reach is the n of n-step and adaptive and
    ``targets.retrace_reach`` for Retrace.

    n-step and adaptive (paper Eq. 1, with the n of Eq. 7 in ``win.n``): the masked-discount sum
    of the window's rewards plus ``gamma^n Q_target(s_n, argmax_a Q(s_n, a))`` where step n - 1
    is not terminal (double DQN; the target network's own max without it), one bootstrap
    evaluation per sample.  Retrace (Munos et al. 2016): ``c = lambda min(1, pi/mu)`` with ``pi``
    the ``target_epsilon``-greedy policy of the online network and ``mu`` the stored behaviour
    probability, over the whole window (2T + 2 evaluations).
    """

    def nstep_target(params, target_params, buf, win):
        boot_obs = buffer_lib.gather_bootstrap(buf, win, "next_obs")
        q_next_target = q_values(target_params, boot_obs)
        select_from = q_values(params, boot_obs) if config.double else q_next_target
        a_star = jnp.argmax(select_from, axis=-1)
        v = jnp.take_along_axis(q_next_target, a_star[:, None], axis=-1)[:, 0]
        g = buffer_lib.nstep_target(buf, win, config.gamma, v)
        return g, win.n.astype(jnp.float32), 1

    def retrace_target(params, target_params, buf, win):
        obs_w = buffer_lib.gather_window(buf, win, "obs")  # [B, T, ...]
        boot_obs = buffer_lib.gather_bootstrap(buf, win, "next_obs")
        pi_w = epsilon_greedy_probs(q_values(params, obs_w), config.target_epsilon)  # [B, T, A]
        v_boot = jnp.sum(
            epsilon_greedy_probs(q_values(params, boot_obs), config.target_epsilon)
            * q_values(target_params, boot_obs), axis=-1)
        g, trace_reach = discrete_retrace(q_values(target_params, obs_w), pi_w, v_boot, buf, win,
                                          config.gamma, config.retrace_lambda)
        return g, trace_reach, 2 * window + 2

    return retrace_target if config.target == "retrace" else nstep_target


def make_trainer(config: DQNConfig, window: int | None = None) -> Trainer:
    """Build the DQN trainer for ``config``.  ``window`` (default ``config.window``) lets several
    variants with different n share one program (the largest n sets it)."""
    config.validate()
    env = envs_lib.make_env(config.env, reset_pool=config.reset_every > 0)
    q_net = networks.make_q_network(env, config.network, config.conv_impl)
    window = int(window or config.window)
    num_envs = config.num_envs
    per_lane = config.buffer_size // num_envs
    iters_per_chunk = config.iters_per_eval
    learning_start_iter = config.learning_starts // num_envs
    target_every_iter = max(1, config.target_update_every // num_envs)
    epsilon_at = linear_schedule(
        config.epsilon_start, config.epsilon_end, config.epsilon_fraction * config.steps
    )
    storage = env.obs_storage_dtype
    tx = optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm) if config.max_grad_norm > 0 else optax.identity(),
        optax.adam(config.lr),
    )

    # matmul_narrow reads boolean planes as they are stored; every other conv_impl takes f32.
    narrow_obs = config.conv_impl == "matmul_narrow"

    def q_values(params, obs):
        return q_net.apply(params, obs if narrow_obs else obs.astype(jnp.float32))

    def init(key, variant: TargetParams) -> DQNState:
        del variant
        key, k_net, k_env = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(k_env, num_envs))
        params = q_net.init(k_net, obs[:1].astype(jnp.float32))
        example = dict(
            obs=jnp.zeros(env.obs_shape, storage),
            next_obs=jnp.zeros(env.obs_shape, storage),
            action=jnp.int32(0),
            reward=jnp.float32(0),
            terminated=jnp.bool_(False),
            truncated=jnp.bool_(False),
            log_mu=jnp.float32(0),
        )
        return strong_types(DQNState(
            params=params,
            target_params=params,
            opt_state=tx.init(params),
            buffer=buffer_lib.init(example, num_envs, per_lane, config.compact_replay,
                                   env.max_episode_steps),
            env_state=env_state,
            obs=obs,
            key=key,
            update_count=jnp.int32(0),
            env_steps=jnp.int32(0),
            episode_return=jnp.zeros(num_envs),
        ))

    compute_target = make_target(config, q_values, window)

    def update(state: DQNState, variant: TargetParams, key):
        buf = state.buffer
        win = buffer_lib.sample(buf, key, config.batch_size, window, state.update_count,
                                n_max=variant.n_max, decay=variant.decay)
        obs0 = buffer_lib.gather(buf, win, "obs")
        a0 = buffer_lib.gather(buf, win, "action")
        g, trace_reach, _ = compute_target(state.params, state.target_params, buf, win)
        g = jax.lax.stop_gradient(g)

        def loss_fn(params):
            q = jnp.take_along_axis(q_values(params, obs0), a0[:, None], axis=-1)[:, 0]
            err = q - g
            per = optax.huber_loss(err, delta=1.0) if config.huber else 0.5 * err**2
            return jnp.mean(per), q

        (loss, q), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        state = state.replace(params=params, opt_state=opt_state,
                              update_count=state.update_count + 1)
        return state, discrete_update_metrics(loss, q, win, trace_reach)

    zero_update_metrics = {k: jnp.float32(0) for k in DISCRETE_UPDATE_METRICS}

    # ------------------------------------------------------------------------------ one iteration
    def iteration(state: DQNState, variant: TargetParams, it):
        key, k_act, k_explore, k_env, k_upd = jax.random.split(state.key, 5)
        eps = epsilon_at(it * num_envs)
        q = q_values(state.params, state.obs)
        action, log_mu = epsilon_greedy_act(k_act, k_explore, q, eps)
        env_state, st = jax.vmap(env.step)(jax.random.split(k_env, num_envs), state.env_state, action)
        transition = dict(
            obs=state.obs.astype(storage), next_obs=st.final_obs.astype(storage), action=action,
            reward=st.reward, terminated=st.terminated, truncated=st.truncated, log_mu=log_mu,
        )
        buf = buffer_lib.add(state.buffer, transition, state.update_count)
        ended = jnp.maximum(st.terminated, st.truncated).astype(jnp.float32)
        ep_ret = state.episode_return + st.reward
        state = state.replace(buffer=buf, env_state=env_state, obs=st.obs, key=key,
                              env_steps=state.env_steps + num_envs,
                              episode_return=ep_ret * (1.0 - ended))

        state, m = learn_if(it >= learning_start_iter, update, state, variant, k_upd,
                            config.updates_per_iter, zero_update_metrics, gate=config.learn_gate,
                            select_fields=("params", "opt_state", "update_count"))
        # A select, not a lax.cond: on a GPU every conditional copies its predicate to the host and
        # waits for the stream to drain, once per iteration; the select is a few small elementwise
        # kernels over the parameters (bit for bit the same values).
        state = state.replace(target_params=tree_select(
            it % target_every_iter == 0, state.params, state.target_params))
        m = dict(m, learning=(it >= learning_start_iter).astype(jnp.float32),
                 episodes=jnp.sum(ended), episode_return_sum=jnp.sum(ended * ep_ret))
        return state, m

    def stacked_iteration(state: DQNState, variant: TargetParams, it):
        # The per-iteration metrics as one [M] vector: one scan output written per iteration
        # rather than one per metric.
        state, m = iteration(state, variant, it)
        return state, jnp.stack([m[k] for k in _METRICS])

    def run_chunk(state: DQNState, variant: TargetParams, chunk):
        state, ms = scan_iterations(stacked_iteration, state, variant, chunk, iters_per_chunk,
                                    config.reset_every, refresh_env_starts(env, num_envs))
        m = {k: ms[:, i] for i, k in enumerate(_METRICS)}
        key, k_eval = jax.random.split(state.key)
        state = state.replace(key=key)

        def greedy_policy(k, obs):
            k1, k2 = jax.random.split(k)
            q = q_values(state.params, obs)
            return epsilon_greedy_act(k1, k2, q, config.eval_epsilon)[0]

        eval_return = evaluate_discrete(env, greedy_policy, k_eval, config.eval_episodes,
                                        env.max_episode_steps)
        return state, chunk_metrics(m, env_steps=state.env_steps, updates=state.update_count,
                                    eval_return=eval_return,
                                    finite_of=(state.params, m["loss"], m["q_mean"]),
                                    **n_distribution(state.buffer, jax.random.fold_in(k_eval, 1),
                                                     window, state.update_count, variant))

    return Trainer.of(config, init, run_chunk, window, learning_start_iter)


def make_train(config: DQNConfig):
    """``train(key) -> (final_state, metrics[num_chunks])``; vmap it over keys for seeds."""
    return make_trainer(config).train

