"""Pure-JAX SAC (Haarnoja et al. 2018) with fixed-n, adaptive-n (paper Algorithm 1) and Retrace
targets, on brax-on-MJX tasks and gymnax's continuous tasks (Pendulum-v1).

The paper's actor-critic side (Sec. 6.1).  Tanh-Gaussian policy (log-probability with the tanh
correction), twin critics with Polyak-averaged targets, automatic entropy tuning (target entropy
``-action_dim``), running observation normalisation (kept in the train state, updated from every
collected observation, applied in every network call), ``num_envs`` parallel envs and
``updates_per_iter`` gradient updates per iteration (one iteration = one step of every env), uniform
random actions before ``learning_starts``.  The whole run is one ``lax.scan`` per evaluation chunk;
``jax.jit(jax.vmap(make_train(config)))(keys)`` trains many seeds in one program.

Targets, per sample with effective n (paper Eq. 1, 7), using ONE evaluation of pi and of the target
critics at the bootstrap observation ``s_n`` whatever n is:
``V(s_n) = min_i Q_target_i(s_n, a') - alpha log pi(a'|s_n), a' ~ pi(.|s_n)``,
``G = sum_{k<n} gamma^k r_k + gamma^n (1 - terminal) V(s_n)``.
Retrace evaluates pi at every window step and the target critics twice per step
(``Q(s_k, a_k)`` and ``V(s_k)``): ``3T + 2`` network forward passes per sample against 2.

Actions live in ``[-1, 1]^d`` (the tanh range) in the policy, in replay and in ``log_mu``; they are
rescaled affinely to the env's bounds only when stepping the env (Pendulum: ``[-2, 2]``).

Analysis (paper Sec. 4-5, :mod:`anstep_jax.analysis`): with ``store_env_state=True`` (gymnax envs
only) every transition also stores the gymnax state before the step (``env_state``) and the true
state after it, before any auto-reset (``next_env_state``); training is otherwise bit-identical.
:func:`analysis_model` and :func:`analysis_params` expose the agent to the analysis (see there for
the choices: soft returns, target critics, min of the twins).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.experimental import compute_on as _compute_on

from anstep_jax import buffer as buffer_lib
from anstep_jax import envs as envs_lib
from anstep_jax import networks
from anstep_jax import targets as targets_lib
from anstep_jax.agents.common import (
    COMPACT_REPLAY_HELP,
    RESET_EVERY_HELP,
    TargetParams,
    Trainer,
    chunk_metrics,
    n_distribution,
    refresh_env_starts,
    scan_iterations,
    strong_types,
    validate_replay,
    when_learning,
    when_learning_select,
)
from anstep_jax.agents.dqn import evaluate_discrete as evaluate
from anstep_jax.agents.dqn import first_episode_return
from anstep_jax.config import ConfigError, RunConfig, _f

LOG_2 = math.log(2.0)
# The metrics of one update, in the order of ``update_from_noise``'s metric vector.
UPDATE_METRICS = ("loss", "actor_loss", "q_mean", "alpha", "entropy", "target_mean", "n_effective",
                  "policy_age", "trace_reach")
# The state fields an update changes (the learner); everything else belongs to acting and replay.
LEARNER_FIELDS = ("params", "target_critic", "actor_opt", "critic_opt", "alpha_opt", "update_count")
# The CUDA stream ``--update-stream 1`` names (SACConfig.update_stream); 0 is XLA's default stream.
UPDATE_STREAM = "gpu_stream:1"


def on_stream(fn, stream: str = UPDATE_STREAM):
    """``fn`` as one computation on the given GPU stream (``"gpu_stream:N"``): JAX's
    ``compute_on`` function form (``compute_on2`` on jax 0.10, ``compute_on`` from 0.11), outputs
    in device memory. Other backends run it as an ordinary call."""
    param = inspect.signature(_compute_on.compute_on).parameters.get("compute_type")
    keyword_form = param is not None and param.kind is inspect.Parameter.KEYWORD_ONLY
    form = _compute_on.compute_on if keyword_form else _compute_on.compute_on2
    return form(fn, compute_type=stream, out_memory_spaces=jax.memory.Space.Device)


@dataclass(frozen=True)
class SACConfig(RunConfig):
    env: str = _f("halfcheetah", "continuous env: a brax MJX task (halfcheetah, hopper, ..., "
                  "swimmer) or gymnax Pendulum-v1 / MountainCarContinuous-v0")
    episode_length: int = _f(1000, "time limit of brax tasks (gymnax envs keep their own)")
    trace_length: int = _f(32, "Retrace window length (trace cut); the paper used 32 on MuJoCo")
    decay: float = _f(100_000.0, "adaptive decay d: policy age (see --decay-unit) at which n "
                      "reaches 1 (the paper's MuJoCo value, in updates)")
    num_envs: int = _f(128, "parallel environments per seed")
    buffer_size: int = _f(1_048_576, "replay capacity in transitions (all lanes together)")
    batch_size: int = _f(512, "minibatch size")
    lr: float = _f(6e-4, "Adam learning rate of actor, critics and temperature")
    updates_per_iter: int = _f(64, "gradient updates per iteration (one iteration = one step of "
                               "all envs); update-to-data ratio = updates_per_iter / num_envs")
    learning_starts: int = _f(8192, "environment steps of uniform random actions before learning")
    tau: float = _f(0.005, "Polyak rate of the target critics")
    init_alpha: float = _f(1.0, "initial entropy temperature")
    autotune: bool = _f(True, "automatic entropy tuning towards target entropy -action_dim")
    target_entropy_scale: float = _f(1.0, "target entropy = -scale * action_dim (brax uses 0.5)")
    reward_scale: float = _f(1.0, "rewards are multiplied by this in the critic targets")
    hidden: int = _f(256, "units of each of the two hidden layers (actor and critics)")
    normalize_obs: bool = _f(True, "running mean/variance observation normalisation")
    max_grad_norm: float = _f(0.0, "global gradient-norm clip (0: off)")
    flat_optimizer: bool = _f(False, "run the actor's and the critics' optimizers on their "
                              "parameters flattened into one vector each (optax.flatten): the "
                              "same Adam arithmetic in a few large kernels instead of one set per "
                              "weight matrix (a lever on a launch-bound update; not timed on a GPU yet)")
    eval_every: int = _f(30_000, "environment steps between deterministic evaluations")
    eval_episodes: int = _f(16, "evaluation episodes (run in parallel)")
    eval_lockstep: bool = _f(False, "step the evaluation episodes inside the training env step "
                             "(one batched physics call, instead of episode-length sequential "
                             "steps after each chunk: for latency-bound simulators such as "
                             "MJX); each chunk then evaluates the policy of its start, and the "
                             "last chunk adds a sequential evaluation of the final policy; needs "
                             "eval_every >= num_envs * episode length")
    steps: int = _f(300_000, "environment steps per seed")
    reset_every: int = _f(0, RESET_EVERY_HELP)
    overlap_updates: bool = _f(False, "run each iteration's gradient updates beside its env step "
                               "instead of after it: they learn from the replay and observation "
                               "normaliser up to the previous iteration (acting is unchanged; "
                               "the first iteration learns nothing), so nothing orders the two "
                               "and XLA's scheduler may interleave them (see --update-stream)")
    soft_nstep: bool = _f(False, "n-step / adaptive targets: add the entropy bonus "
                          "-alpha log mu(a_k|s_k) to the reward of every window step after the "
                          "first (a soft n-step return, with the behaviour's stored log-probability: "
                          "one read of the replay, no network evaluation). Off: the bonus only in "
                          "V(s_n), as docs/design.md fixes the target")
    update_stream: int = _f(0, "with --overlap-updates: 0 leaves the updates on XLA's default "
                            "stream; N > 0 annotates them for CUDA stream N (jax compute_on; needs "
                            "XLA_FLAGS=--xla_gpu_experimental_stream_annotation=true). The "
                            "annotation aborted XLA's GPU compiler on jax 0.11.2 (H100, "
                            "2026-12-14: hlo_computation.cc:185 param_no check), so it is opt-in")
    compact_replay: bool = _f(False, COMPACT_REPLAY_HELP)
    store_env_state: bool = _f(False, "also store the gymnax env state before each step and the "
                               "true state after it (before any auto-reset) in replay, for "
                               "anstep_jax.analysis (gymnax envs only; training is unchanged)")

    def validate(self) -> None:
        super().validate()
        envs_lib.check_env_name(self.env, discrete=False)
        if self.store_env_state and self.env in envs_lib.BRAX_ENVS:
            raise ConfigError(f"--store-env-state is only supported for gymnax envs, not {self.env!r}")
        if self.episode_length < 1:
            raise ConfigError(f"--episode-length must be >= 1, got {self.episode_length}")
        if self.soft_nstep and self.target == "retrace":
            raise ConfigError("--soft-nstep is for the nstep and adaptive targets (Retrace's "
                              "V(s_k) terms already carry the entropy bonus)")
        if self.update_stream < 0 or (self.update_stream > 0 and not self.overlap_updates):
            raise ConfigError(f"--update-stream must be >= 0 and needs --overlap-updates, got "
                              f"{self.update_stream}")
        if self.reset_every < 0:
            raise ConfigError(f"--reset-every must be >= 0, got {self.reset_every}")
        if self.reset_every > 0 and self.store_env_state:
            raise ConfigError("--store-env-state needs gymnax's own auto-reset: leave --reset-every at 0")
        if self.eval_lockstep:
            episode = (self.episode_length if self.env in envs_lib.BRAX_ENVS
                       else envs_lib.make_env(self.env).max_episode_steps)
            if self.iters_per_eval < episode:
                raise ConfigError(
                    f"--eval-lockstep needs --eval-every (and --steps) >= num_envs * episode "
                    f"length = {self.num_envs * episode} (a whole evaluation episode within each "
                    f"chunk), got chunks of {self.iters_per_eval * self.num_envs} env steps")
        validate_replay(self)
        if not self.lr > 0:
            raise ConfigError(f"--lr must be > 0, got {self.lr}")
        if self.learning_starts < 0:
            raise ConfigError(f"--learning-starts must be >= 0, got {self.learning_starts}")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"--tau must be in (0, 1], got {self.tau}")
        if not self.init_alpha > 0:
            raise ConfigError(f"--init-alpha must be > 0, got {self.init_alpha}")
        if self.hidden < 1:
            raise ConfigError(f"--hidden must be >= 1, got {self.hidden}")
        if self.max_grad_norm < 0:
            raise ConfigError(f"--max-grad-norm must be >= 0, got {self.max_grad_norm}")


@struct.dataclass
class ObsNorm:
    """Running mean / variance of observations (parallel Welford / Chan et al. merge)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array  # float32 scalar

    @staticmethod
    def create(obs_shape) -> ObsNorm:
        return ObsNorm(jnp.zeros(obs_shape), jnp.ones(obs_shape), jnp.float32(0))

    def update(self, batch: jax.Array) -> ObsNorm:
        batch = batch.astype(jnp.float32)
        b = jnp.float32(batch.shape[0])
        b_mean = jnp.mean(batch, axis=0)
        b_var = jnp.var(batch, axis=0)
        total = self.count + b
        delta = b_mean - self.mean
        mean = self.mean + delta * b / total
        m2 = self.var * self.count + b_var * b + delta**2 * self.count * b / total
        return ObsNorm(mean=mean, var=m2 / total, count=total)

    def __call__(self, obs: jax.Array) -> jax.Array:
        z = (obs.astype(jnp.float32) - self.mean) / jnp.sqrt(self.var + 1e-8)
        return jnp.clip(z, -10.0, 10.0)


@struct.dataclass
class SACParams:
    actor: dict
    critic: dict
    log_alpha: jax.Array


@struct.dataclass
class LockstepEval:
    """Evaluation episodes stepped with the training envs (``SACConfig.eval_lockstep``): the
    deterministic policy of a snapshot taken at the chunk's start, ``E = eval_episodes`` envs."""

    actor: dict  # the snapshot's actor parameters
    obs_norm: ObsNorm  # and its observation normaliser
    env_state: object  # [E]
    obs: jax.Array  # [E, ...]
    episode_return: jax.Array  # [E], of each env's first episode
    alive: jax.Array  # [E], 1 until that episode ends
    env_steps: jax.Array  # env steps of training when the snapshot was taken


@struct.dataclass
class SACState:
    params: SACParams
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    obs_norm: ObsNorm
    buffer: buffer_lib.BufferState
    env_state: object
    obs: jax.Array
    key: jax.Array
    update_count: jax.Array  # learner updates so far (the policy-age clock)
    env_steps: jax.Array
    episode_return: jax.Array  # [num_envs]
    lockstep: LockstepEval | None = None  # only with SACConfig.eval_lockstep
    # Only with SACConfig.overlap_updates: the last iteration's transition (``transition``, its
    # ``stamp`` and whether there is one, ``valid``), added to the replay by the next updates.
    pending: dict | None = None


# ---------------------------------------------------------------------------- tanh-Gaussian policy
def _normal_log_prob(u, mean, log_std):
    return -0.5 * ((u - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)


def _tanh_log_det(u):
    """``log(1 - tanh(u)^2)``, stably: ``2 (log 2 - u - softplus(-2u))``."""
    return 2.0 * (LOG_2 - u - jax.nn.softplus(-2.0 * u))


def sample_tanh_gaussian(key, mean, log_std):
    """``a = tanh(u), u ~ N(mean, std)`` and ``log pi(a)`` with the tanh correction, [..., d] / [...]."""
    return tanh_gaussian_from_noise(jax.random.normal(key, mean.shape), mean, log_std)


def tanh_gaussian_from_noise(eps, mean, log_std):
    """:func:`sample_tanh_gaussian` with its standard-normal draw ``eps`` (``mean``'s shape) given."""
    u = mean + jnp.exp(log_std) * eps
    log_prob = jnp.sum(_normal_log_prob(u, mean, log_std) - _tanh_log_det(u), axis=-1)
    return jnp.tanh(u), log_prob


def tanh_gaussian_log_prob(action, mean, log_std, eps: float = 1e-6):
    """``log pi(a)`` of a given action in ``(-1, 1)^d`` (clipped by ``eps`` off the bounds)."""
    a = jnp.clip(action, -1.0 + eps, 1.0 - eps)
    u = jnp.arctanh(a)
    return jnp.sum(_normal_log_prob(u, mean, log_std) - jnp.log1p(-a * a), axis=-1)


def sample_behaviour(key, mean, log_std):
    """An action of the behaviour policy mu and the ``log mu(a)`` the buffer stores, [..., d] / [...].

    ``log mu`` is :func:`tanh_gaussian_log_prob` of the stored action, the very function Retrace
    applies to the same float32 action for ``log pi`` (Eq. 8's ratio ``pi / mu``), so data of
    age 0 has ratio 1. The sampler's own log-density, exact in the pre-tanh ``u``, is not: once
    ``tanh(u)`` comes within float32's reach of 1 (|u| above about 7, where the recomputation
    clips) the two differ by nats, and with a wide policy (6-d, log std 1.5) half the fresh
    traces would be cut below 0.9 (tested)."""
    action, _ = sample_tanh_gaussian(key, mean, log_std)
    return action, tanh_gaussian_log_prob(action, mean, log_std)


def uniform_log_prob(action_dim: int) -> float:
    """Density of the uniform warm-up policy on ``[-1, 1]^d``: ``-d log 2``."""
    return -action_dim * LOG_2


# ---------------------------------------------------------------------------- networks, targets
@dataclass(frozen=True)
class SACParts:
    """The env, networks and pure target functions of one config (shared by the trainer and the
    tests).  ``nstep_target`` / ``retrace_target`` have the signature
    ``(key, params, target_critic, obs_norm, buffer, window, alpha) -> [B] targets``;
    ``target_noise(key, B, T)`` draws the target's random numbers (a pytree) and
    ``target_from_noise`` is the configured target with them given (first argument the noise),
    returning ``(targets [B], trace reaches [B])`` such that
    ``target(key, ...) == target_from_noise(target_noise(key, B, T), ...)[0]``; the reach is
    the n of n-step and adaptive and ``targets.retrace_reach`` for Retrace."""

    env: envs_lib.Env
    actor_net: networks.TanhGaussianActor
    critic_net: networks.TwinQNetwork
    window: int
    policy: object
    q_values: object
    soft_value: object
    nstep_target: object
    retrace_target: object
    to_env_action: object
    target_noise: object = None
    target_from_noise: object = None


def make_env_for(config: SACConfig) -> envs_lib.Env:
    if config.env in envs_lib.BRAX_ENVS:
        env = envs_lib.make_env(config.env, episode_length=config.episode_length,
                                reset_pool=config.reset_every > 0)
    else:
        env = envs_lib.make_env(config.env, reset_pool=config.reset_every > 0)
    if env.discrete:
        raise ConfigError(f"env {config.env!r} has discrete actions; SAC needs a continuous env")
    return env


def build(config: SACConfig, window: int | None = None) -> SACParts:
    env = make_env_for(config)
    act_dim = env.num_actions
    actor_net = networks.TanhGaussianActor(action_dim=act_dim, hidden=(config.hidden,) * 2)
    critic_net = networks.TwinQNetwork(hidden=(config.hidden,) * 2)
    window = int(window or config.window)
    low, high = env.action_low, env.action_high

    def to_env_action(a):
        return low + 0.5 * (a + 1.0) * (high - low)

    def norm(obs_norm, obs):
        return obs_norm(obs) if config.normalize_obs else obs.astype(jnp.float32)

    def policy(actor_params, obs_norm, obs):
        return actor_net.apply(actor_params, norm(obs_norm, obs))

    def q_values(critic_params, obs_norm, obs, action):
        return critic_net.apply(critic_params, norm(obs_norm, obs), action)  # [..., 2]

    def soft_value_from_noise(eps, params, target_critic, obs_norm, obs, alpha):
        """``min_i Q_target_i(s, a') - alpha log pi(a'|s)``, ``a' ~ pi(.|s)`` drawn with the
        standard-normal ``eps`` [..., d]; also pi's (mean, log_std)."""
        mean, log_std = policy(params.actor, obs_norm, obs)
        a, logp = tanh_gaussian_from_noise(eps, mean, log_std)
        q = jnp.min(q_values(target_critic, obs_norm, obs, a), axis=-1)
        return q - alpha * logp, (mean, log_std)

    def soft_value(key, params, target_critic, obs_norm, obs, alpha):
        """:func:`soft_value_from_noise` with ``eps ~ N(0, 1)`` drawn from ``key``."""
        eps = jax.random.normal(key, obs.shape[:-1] + (act_dim,))
        return soft_value_from_noise(eps, params, target_critic, obs_norm, obs, alpha)

    def nstep_noise(key, batch, window):
        del window
        return jax.random.normal(key, (batch, act_dim))

    def nstep_from_noise(eps, params, target_critic, obs_norm, buf, win, alpha, soft=None):
        """``soft``: the row's 0/1 ``TargetParams.soft_nstep`` where a program mixes soft and
        plain rows (``config.soft_nstep`` is then on, so the bonus is computed); None: the config's."""
        boot_obs = buffer_lib.gather_bootstrap(buf, win, "next_obs")
        v, _ = soft_value_from_noise(eps, params, target_critic, obs_norm, boot_obs, alpha)
        reward = config.reward_scale * win.reward
        if config.soft_nstep:  # -alpha log mu(a_k|s_k) at the window steps after the first
            log_mu = buffer_lib.gather_window(buf, win, "log_mu")  # [B, T]
            later = jnp.arange(reward.shape[1])[None, :] > 0
            bonus = jnp.where(later, alpha * log_mu, 0.0)
            reward = reward - (bonus if soft is None else bonus * soft)
        return (buffer_lib.nstep_target(buf, win.replace(reward=reward), config.gamma, v),
                win.n.astype(jnp.float32))

    def retrace_noise(key, batch, window):
        k_w, k_b = jax.random.split(key)
        return (jax.random.normal(k_w, (batch, window, act_dim)),
                jax.random.normal(k_b, (batch, act_dim)))

    def retrace_from_noise(noise, params, target_critic, obs_norm, buf, win, alpha, soft=None):
        del soft  # Retrace's V(s_k) terms carry the entropy bonus already
        eps_w, eps_b = noise
        obs_w = buffer_lib.gather_window(buf, win, "obs")  # [B, T, obs]
        act_w = buffer_lib.gather_window(buf, win, "action")  # [B, T, d]
        log_mu_w = buffer_lib.gather_window(buf, win, "log_mu")  # [B, T]
        boot_obs = buffer_lib.gather_bootstrap(buf, win, "next_obs")
        v_w, (mean_w, log_std_w) = soft_value_from_noise(eps_w, params, target_critic, obs_norm,
                                                         obs_w, alpha)
        v_boot, _ = soft_value_from_noise(eps_b, params, target_critic, obs_norm, boot_obs, alpha)
        v_next = targets_lib.next_state_values(v_w, v_boot, win.n)  # V(s_{k+1}) [B, T]
        q_taken = jnp.min(q_values(target_critic, obs_norm, obs_w, act_w), axis=-1)
        log_pi = tanh_gaussian_log_prob(act_w, mean_w, log_std_w)
        traces = targets_lib.retrace_coefficients(log_pi, log_mu_w, config.retrace_lambda)
        reward = config.reward_scale * win.reward
        g = targets_lib.retrace_return(
            q_taken, v_next, reward, buffer_lib.discounts(win, config.gamma), traces, win.n
        )
        return g, targets_lib.retrace_reach(traces, win.n)

    def with_key(noise_fn, from_noise):
        def target(key, params, target_critic, obs_norm, buf, win, alpha):
            noise = noise_fn(key, win.slot.shape[0], win.slot.shape[1])
            return from_noise(noise, params, target_critic, obs_norm, buf, win, alpha)[0]
        return target

    is_retrace = config.target == "retrace"
    return SACParts(env=env, actor_net=actor_net, critic_net=critic_net, window=window,
                    policy=policy, q_values=q_values, soft_value=soft_value,
                    nstep_target=with_key(nstep_noise, nstep_from_noise),
                    retrace_target=with_key(retrace_noise, retrace_from_noise),
                    to_env_action=to_env_action,
                    target_noise=retrace_noise if is_retrace else nstep_noise,
                    target_from_noise=retrace_from_noise if is_retrace else nstep_from_noise)


# ------------------------------------------------------------------------------------- trainer
def make_trainer(config: SACConfig, window: int | None = None) -> Trainer:
    """Build the SAC trainer for ``config``.  ``window`` (default ``config.window``) lets several
    variants with different n share one program (the largest n sets it)."""
    return make_learner(config, window).trainer


@dataclass(frozen=True)
class Learner:
    """The trainer plus its pure pieces (``update(state, variant, key) -> (state, metrics)`` is
    one gradient step; benchmarks time it on its own.  ``learn(state, variant, key)`` is the
    trainer's ``updates_per_iter`` updates with their mean metrics, ``update_noise(key)`` and
    ``update_from_noise(state, variant, noise) -> (state, metric vector)`` the two halves of
    ``update``)."""

    trainer: Trainer
    parts: SACParts
    update: object
    iteration: object
    target_evals: int
    learn: object = None
    update_noise: object = None
    update_from_noise: object = None


def make_learner(config: SACConfig, window: int | None = None) -> Learner:
    config.validate()
    parts = build(config, window)
    env, actor_net, critic_net, window = parts.env, parts.actor_net, parts.critic_net, parts.window
    policy, q_values, to_env_action = parts.policy, parts.q_values, parts.to_env_action
    act_dim = env.num_actions
    num_envs, batch = config.num_envs, config.batch_size
    per_lane = config.buffer_size // num_envs
    iters_per_chunk = config.iters_per_eval
    learning_start_iter = -(-config.learning_starts // num_envs)  # ceil
    is_retrace = config.target == "retrace"
    target_entropy = -config.target_entropy_scale * act_dim
    store_state = bool(config.store_env_state)
    raw_step = _gymnax_true_next_state(config.env) if store_state else None
    lockstep, num_eval = bool(config.eval_lockstep), config.eval_episodes

    def deterministic_action(actor_params, obs_norm, obs):
        mean, _ = policy(actor_params, obs_norm, obs)
        return to_env_action(jnp.tanh(mean))

    def start_lockstep(key, params, obs_norm, env_steps) -> LockstepEval:
        """Fresh evaluation episodes for the current policy.  The reset keys are those of
        :func:`evaluate` with the same ``key``, so both evaluate the same initial states."""
        key_reset, _ = jax.random.split(key)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(key_reset, num_eval))
        return LockstepEval(actor=params.actor, obs_norm=obs_norm, env_state=env_state, obs=obs,
                            episode_return=jnp.zeros(num_eval), alive=jnp.ones(num_eval),
                            env_steps=jnp.asarray(env_steps, jnp.int32))

    def make_tx():
        clip = optax.clip_by_global_norm(config.max_grad_norm) if config.max_grad_norm > 0 else optax.identity()
        tx = optax.chain(clip, optax.adam(config.lr))
        return optax.flatten(tx) if config.flat_optimizer else tx

    actor_tx, critic_tx, alpha_tx = make_tx(), make_tx(), optax.adam(config.lr)

    def init(key, variant: TargetParams) -> SACState:
        del variant
        key, k_actor, k_critic, k_env = jax.random.split(key, 4)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(k_env, num_envs))
        dummy_obs = jnp.zeros((1,) + env.obs_shape)
        dummy_act = jnp.zeros((1, act_dim))
        params = SACParams(
            actor=actor_net.init(k_actor, dummy_obs),
            critic=critic_net.init(k_critic, dummy_obs, dummy_act),
            log_alpha=jnp.log(jnp.float32(config.init_alpha)),
        )
        example = dict(
            obs=jnp.zeros(env.obs_shape, jnp.float32),
            next_obs=jnp.zeros(env.obs_shape, jnp.float32),
            action=jnp.zeros((act_dim,), jnp.float32),
            reward=jnp.float32(0),
            terminated=jnp.bool_(False),
            truncated=jnp.bool_(False),
            log_mu=jnp.float32(0),
        )
        if store_state:
            one_state = jax.tree.map(lambda x: x[0], env_state)
            example.update(env_state=one_state, next_env_state=one_state)
        state = SACState(
            params=params,
            target_critic=params.critic,
            actor_opt=actor_tx.init(params.actor),
            critic_opt=critic_tx.init(params.critic),
            alpha_opt=alpha_tx.init(params.log_alpha),
            obs_norm=ObsNorm.create(env.obs_shape),
            buffer=buffer_lib.init(example, num_envs, per_lane, config.compact_replay,
                                   env.max_episode_steps),
            env_state=env_state,
            obs=obs,
            key=key,
            update_count=jnp.int32(0),
            env_steps=jnp.int32(0),
            episode_return=jnp.zeros(num_envs),
        )
        if lockstep:  # a placeholder of the right structure: every chunk starts a fresh one
            state = state.replace(lockstep=start_lockstep(key, params, state.obs_norm, 0))
        if config.overlap_updates:  # no transition yet: the first add is a no-op
            state = state.replace(pending=dict(
                transition=jax.tree.map(lambda x: jnp.zeros((num_envs,) + x.shape, x.dtype), example),
                stamp=jnp.int32(0), valid=jnp.bool_(False)))
        return strong_types(state)

    # Network forward passes per sample for the target (actor + critic, a twin counts once).
    target_evals = 3 * window + 2 if is_retrace else 2

    def update_noise(key):
        """The random numbers of one update (a pytree): the replay draws, the target's noise and
        the actor's.  They depend on ``key`` only, so :func:`learn` draws those of all its updates
        in one batched call (``jax.vmap``: the very numbers each update would draw) and the update
        loop holds no random-number kernels."""
        k_sample, k_target, k_actor = jax.random.split(key, 3)
        lane, u = buffer_lib.sample_draws(k_sample, batch, num_envs)
        return dict(lane=lane, u=u, target=parts.target_noise(k_target, batch, window),
                    actor=jax.random.normal(k_actor, (batch, act_dim)))

    def update_from_noise(state: SACState, variant: TargetParams, noise):
        """One gradient update with its random numbers given; returns the state and the metrics
        as one vector (``UPDATE_METRICS`` order: one output per update in a scan, not eight)."""
        buf, params, obs_norm = state.buffer, state.params, state.obs_norm
        win = buffer_lib.sample_drawn(buf, noise["lane"], noise["u"], window, state.update_count,
                                      n_max=variant.n_max, decay=variant.decay)
        obs0 = buffer_lib.gather(buf, win, "obs")
        a0 = buffer_lib.gather(buf, win, "action")
        alpha = jnp.exp(params.log_alpha)
        g, trace_reach = jax.lax.stop_gradient(parts.target_from_noise(
            noise["target"], params, state.target_critic, obs_norm, buf, win, alpha,
            soft=variant.soft_nstep))

        def critic_loss_fn(critic_params):
            q = q_values(critic_params, obs_norm, obs0, a0)  # [B, 2]
            return 0.5 * jnp.mean(jnp.sum((q - g[:, None]) ** 2, axis=-1)), q

        (critic_loss, q), c_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(params.critic)
        c_upd, critic_opt = critic_tx.update(c_grads, state.critic_opt, params.critic)
        critic = optax.apply_updates(params.critic, c_upd)

        def actor_loss_fn(actor_params):
            mean, log_std = policy(actor_params, obs_norm, obs0)
            a, logp = tanh_gaussian_from_noise(noise["actor"], mean, log_std)
            q_pi = jnp.min(q_values(critic, obs_norm, obs0, a), axis=-1)
            return jnp.mean(alpha * logp - q_pi), logp

        (actor_loss, logp), a_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(params.actor)
        a_upd, actor_opt = actor_tx.update(a_grads, state.actor_opt, params.actor)
        actor = optax.apply_updates(params.actor, a_upd)

        # The per-sample means of the metrics (and of log pi, for the temperature) in one reduction.
        means = jnp.mean(jnp.stack([q[:, 0], q[:, 1], g, logp, win.n.astype(jnp.float32),
                                    win.policy_age.astype(jnp.float32), trace_reach]), axis=1)
        entropy = -means[3]
        if config.autotune:
            # d/d log_alpha of exp(log_alpha) * E[-log pi - target_entropy] (log pi held fixed).
            alpha_grad = jax.lax.stop_gradient(alpha * (entropy - target_entropy))
            al_upd, alpha_opt = alpha_tx.update(alpha_grad, state.alpha_opt, params.log_alpha)
            log_alpha = optax.apply_updates(params.log_alpha, al_upd)
        else:
            alpha_opt, log_alpha = state.alpha_opt, params.log_alpha

        target_critic = optax.incremental_update(critic, state.target_critic, config.tau)
        state = state.replace(
            params=SACParams(actor=actor, critic=critic, log_alpha=log_alpha),
            target_critic=target_critic, actor_opt=actor_opt, critic_opt=critic_opt,
            alpha_opt=alpha_opt, update_count=state.update_count + 1,
        )
        metrics = jnp.stack([critic_loss, actor_loss, 0.5 * (means[0] + means[1]), alpha, entropy,
                             means[2], means[4], means[5], means[6]])
        return state, metrics

    def update(state: SACState, variant: TargetParams, key):
        """One gradient update drawing its random numbers from ``key``; metrics as a dict."""
        state, metrics = update_from_noise(state, variant, update_noise(key))
        return state, dict(zip(UPDATE_METRICS, metrics, strict=True))

    def learn(state: SACState, variant: TargetParams, key):
        """``updates_per_iter`` updates (a scan) and their mean metrics: the same updates as
        ``common.learn_if``'s scan of ``update`` over ``split(key, updates_per_iter)``, with the
        random numbers of all of them drawn before the loop, in one batched call."""
        noise = jax.vmap(update_noise)(jax.random.split(key, config.updates_per_iter))
        state, metrics = jax.lax.scan(lambda s, z: update_from_noise(s, variant, z), state, noise)
        return state, dict(zip(UPDATE_METRICS, jnp.mean(metrics, axis=0), strict=True))

    zero_update_metrics = {k: jnp.float32(0) for k in UPDATE_METRICS}

    # ------------------------------------------------------------------------------ one iteration
    @jax.jit
    def learner_updates(learner: dict, buffer, pending: dict, obs_norm, variant: TargetParams,
                        learning, key):
        """``overlap_updates``' computation: add the previous iteration's transition
        (``pending``) to the replay, then :func:`learn` on the learner fields
        (``LEARNER_FIELDS``) from that replay and ``obs_norm``. Returns the learner fields, the
        replay and the metrics. Nothing here reads this iteration's env step, and the replay is
        written and read inside this one computation (in place: no copy of the storage)."""
        buffer = buffer_lib.add(buffer, pending["transition"], pending["stamp"],
                                advance=pending["valid"])
        # Placeholders for the fields learn never reads (acting: envs, obs, returns).
        s = SACState(**learner, buffer=buffer, obs_norm=obs_norm, env_state=None, obs=None,
                     key=key, env_steps=None, episode_return=None)
        # A select, not a cond: no predicate for the host to wait on inside the side stream.
        s, m = when_learning_select(learning, lambda s: learn(s, variant, key), s,
                                    zero_update_metrics, LEARNER_FIELDS)
        return {f: getattr(s, f) for f in LEARNER_FIELDS}, s.buffer, m

    overlapped_updates = None
    if config.overlap_updates:
        overlapped_updates = (on_stream(learner_updates, f"gpu_stream:{config.update_stream}")
                              if config.update_stream > 0 else learner_updates)

    def iteration(state: SACState, variant: TargetParams, it):
        key, k_act, k_env, k_upd = jax.random.split(state.key, 4)
        warmup = it < learning_start_iter
        learning = ~warmup
        if config.overlap_updates:
            # The replay up to the previous iteration: nothing here waits on this env step. The
            # first iteration has no previous transition, so it never learns.
            learning = jnp.logical_and(learning, it >= 1)
            learned, buf_upd, m_upd = overlapped_updates(
                {f: getattr(state, f) for f in LEARNER_FIELDS}, state.buffer, state.pending,
                state.obs_norm, variant, learning, k_upd)

        def random_act(_):
            a = jax.random.uniform(k_act, (num_envs, act_dim), minval=-1.0, maxval=1.0)
            return a, jnp.full((num_envs,), uniform_log_prob(act_dim), jnp.float32)

        def policy_act(_):
            mean, log_std = policy(state.params.actor, state.obs_norm, state.obs)
            return sample_behaviour(k_act, mean, log_std)

        action, log_mu = jax.lax.cond(warmup, random_act, policy_act, None)
        if lockstep:  # one batched step of the training envs and the evaluation envs
            ev = state.lockstep
            both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), state.env_state, ev.env_state)
            both_action = jnp.concatenate(
                [to_env_action(action), deterministic_action(ev.actor, ev.obs_norm, ev.obs)])
            step_keys = jax.random.split(k_env, num_envs + num_eval)
            train_keys = step_keys[:num_envs]
            both, both_st = jax.vmap(env.step)(step_keys, both, both_action)
            def split(tree):  # (training rows, evaluation rows)
                return (jax.tree.map(lambda x: x[:num_envs], tree),
                        jax.tree.map(lambda x: x[num_envs:], tree))

            (env_state, eval_env_state), (st, est) = split(both), split(both_st)
            ret, alive = first_episode_return(ev.episode_return, ev.alive, est)
            ev = ev.replace(env_state=eval_env_state, obs=est.obs, episode_return=ret, alive=alive)
        else:
            train_keys = jax.random.split(k_env, num_envs)
            env_state, st = jax.vmap(env.step)(train_keys, state.env_state, to_env_action(action))
        transition = dict(
            obs=state.obs.astype(jnp.float32), next_obs=st.final_obs.astype(jnp.float32),
            action=action, reward=st.reward, terminated=st.terminated, truncated=st.truncated,
            log_mu=log_mu,
        )
        if store_state:
            # The training rows' keys of the auto-resetting step above (lockstep or not), so this
            # is the very s_{t+1} of a stochastic step too.
            nxt = jax.vmap(raw_step)(train_keys, state.env_state, to_env_action(action))
            transition.update(env_state=state.env_state, next_env_state=nxt)
        if config.overlap_updates:  # added by the next iteration's updates
            buf = buf_upd
            state = state.replace(pending=dict(transition=transition, stamp=state.update_count,
                                               valid=jnp.bool_(True)))
        else:
            buf = buffer_lib.add(state.buffer, transition, state.update_count)
        ended = jnp.maximum(st.terminated, st.truncated).astype(jnp.float32)
        ep_ret = state.episode_return + st.reward
        state = state.replace(buffer=buf, env_state=env_state, obs=st.obs, key=key,
                              obs_norm=state.obs_norm.update(state.obs),
                              env_steps=state.env_steps + num_envs,
                              episode_return=ep_ret * (1.0 - ended))
        if lockstep:
            state = state.replace(lockstep=ev)

        if config.overlap_updates:
            state, m = state.replace(**learned), m_upd
        else:
            state, m = when_learning(learning, lambda s: learn(s, variant, k_upd), state,
                                     zero_update_metrics)
        m = dict(m, learning=learning.astype(jnp.float32),
                 episodes=jnp.sum(ended), episode_return_sum=jnp.sum(ended * ep_ret))
        return state, m

    def sequential_eval(state: SACState, key):
        """Mean return of ``eval_episodes`` parallel episodes of the deterministic policy, run
        after training (``env.max_episode_steps`` sequential env steps)."""
        def deterministic_policy(k, obs):
            del k
            return deterministic_action(state.params.actor, state.obs_norm, obs)

        return evaluate(env, deterministic_policy, key, num_eval, env.max_episode_steps)

    def run_chunk(state: SACState, variant: TargetParams, chunk):
        if lockstep:  # evaluate this chunk's starting policy alongside its training
            key, k_lock = jax.random.split(state.key)
            state = state.replace(key=key, lockstep=start_lockstep(
                k_lock, state.params, state.obs_norm, state.env_steps))
        state, m = scan_iterations(iteration, state, variant, chunk, iters_per_chunk,
                                   config.reset_every, refresh_env_starts(env, num_envs))
        key, k_eval = jax.random.split(state.key)
        state = state.replace(key=key)
        if lockstep:
            # The last chunk also evaluates the final policy, sequentially (its lockstep result,
            # of the chunk's start, is dropped): a run's last row is always its final policy.
            last = jnp.asarray(chunk) == config.num_evals - 1
            eval_return, eval_env_steps = jax.lax.cond(
                last, lambda s: (sequential_eval(s, k_eval), s.env_steps),
                lambda s: (jnp.mean(s.lockstep.episode_return), s.lockstep.env_steps), state)
        else:
            eval_return, eval_env_steps = sequential_eval(state, k_eval), state.env_steps
        metrics = chunk_metrics(
            m, env_steps=state.env_steps, updates=state.update_count, eval_return=eval_return,
            eval_env_steps=eval_env_steps,
            finite_of=(state.params, m["loss"], m["q_mean"], m["actor_loss"]),
            extra_means=("actor_loss", "target_mean", "entropy"),
            alpha=jnp.exp(state.params.log_alpha), target_net_evals=jnp.float32(target_evals),
            **n_distribution(state.buffer, jax.random.fold_in(k_eval, 1), window,
                             state.update_count, variant))
        return state, metrics

    trainer = Trainer.of(config, init, run_chunk, window, learning_start_iter)
    return Learner(trainer=trainer, parts=parts, update=update, iteration=iteration,
                   target_evals=target_evals, learn=learn, update_noise=update_noise,
                   update_from_noise=update_from_noise)


def make_train(config: SACConfig):
    """``train(key) -> (final_state, metrics[num_chunks])``; vmap it over keys for seeds."""
    return make_trainer(config).train


# ------------------------------------------------------------------------------------- analysis
def _gymnax_true_next_state(env_name: str):
    """``(key, state, env_action) -> s_{t+1}``: the gymnax state after the step *before* any
    auto-reset, drawn with the same key split as gymnax's auto-resetting ``env.step`` (so it is the
    very state the env adapter stepped to whenever the episode did not end)."""
    import gymnax

    if env_name not in envs_lib.GYMNAX_CONTINUOUS:
        raise ConfigError(f"--store-env-state is only supported for gymnax envs, not {env_name!r}")
    env, params = gymnax.make(env_name)

    def true_next(key, state, action):
        key_step, _ = jax.random.split(key)
        return env.step_env(key_step, state, action, params)[1]

    return true_next


@struct.dataclass
class AnalysisParams:
    """What :func:`analysis_model`'s functions need of a :class:`SACState` (see
    :func:`analysis_params`): the actor, the critic used in the bootstrap, the observation
    normaliser and the temperature."""

    actor: dict
    critic: dict
    obs_norm: ObsNorm
    alpha: jax.Array


def analysis_params(state: SACState, critic: str = "target") -> AnalysisParams:
    """The analysis view of a trained state.  ``critic="target"`` (default) uses the Polyak target
    critics, which is what the agent's targets bootstrap from; ``"online"`` the trained critics."""
    if critic not in ("target", "online"):
        raise ValueError(f"critic must be 'target' or 'online', got {critic!r}")
    return AnalysisParams(
        actor=state.params.actor,
        critic=state.target_critic if critic == "target" else state.params.critic,
        obs_norm=state.obs_norm,
        alpha=jnp.exp(state.params.log_alpha),
    )


def analysis_model(config: SACConfig, soft: bool = True, reduce: str = "min",
                   value_samples: int = 4):
    """SAC as :class:`anstep_jax.analysis.groundtruth.AnalysisModel` (gymnax Pendulum-v1).

    Params are :class:`AnalysisParams` (:func:`analysis_params`).  The choices:

    * ``Q(s, a)``: ``min_i Q_i(s, a)`` of the twin critics (``reduce="min"``, what the agent's
      bootstrap uses; ``"mean"`` for their average), of the target critics by default.
    * pi: the current tanh-Gaussian policy (stochastic, as in the bootstrap); actions in
      ``[-1, 1]``, mapped to the env's torque range only inside ``sim_step``.
    * ``soft=True`` (default): everything is about the *soft* value the SAC critic estimates.
      Every state after the first of a trajectory from ``(s, a)`` pays the entropy bonus
      ``alpha H(pi(.|s_k))`` (``state_bonus``), in the MC ground truth, on the stored window and
      on the fresh trajectory alike, and ``V_Q(s) = E_{a~pi} Q(s, a) + alpha H(pi(.|s))``.  So
      ``q_pi`` is the soft ``Q`` of pi, ``q(s, a) = r + gamma E[V(s')]``, the quantity the critic's
      fixed point is.  The bonus is the entropy of pi at the state (Gaussian part in closed form,
      the tanh correction by ``value_samples`` samples), not ``-alpha log pi(a_k|s_k)`` of the
      behaviour action, so off-policy actions do not enter through the bonus.  Note: the agent's
      own n-step target adds no bonus at the intermediate states ``s_1 .. s_{n-1}``; for ``n > 1``
      the analysed target is the agent's plus ``sum_{1<=k<n} gamma^k alpha H(pi(.|s_k))`` (equal at
      n = 1).  ``soft=False``: no entropy anywhere (hard returns of pi, ``V_Q = E_pi Q``); the soft
      critic then differs from the hard ``q_pi`` by the entropy bonus it learned, which lands in
      the approximation error.
    * ``alpha`` is the temperature at the snapshot (held fixed for the measurement).
    * ``value``: the expectation over pi by ``value_samples`` samples (unbiased; the agent uses 1).

    Requires ``reward_scale == 1`` (the stored and simulated rewards are unscaled).
    """
    import gymnax

    from anstep_jax.analysis.groundtruth import AnalysisModel

    if config.env != "Pendulum-v1":
        raise ConfigError(f"the SAC analysis model covers gymnax Pendulum-v1 only, got {config.env!r}")
    if config.reward_scale != 1.0:
        raise ConfigError("the SAC analysis model needs --reward-scale 1")
    if reduce not in ("min", "mean"):
        raise ValueError(f"reduce must be 'min' or 'mean', got {reduce!r}")
    parts = build(config)
    genv, gparams = gymnax.make(config.env)
    m = int(value_samples)
    half_log_2pi_e = 0.5 * math.log(2 * math.pi * math.e)

    def sim_step(key, state, action):
        obs, nxt, reward, _, _ = genv.step_env(key, state, parts.to_env_action(action), gparams)
        return obs, nxt, jnp.asarray(reward, jnp.float32), jnp.bool_(False)  # no terminals

    def obs_of(state):
        return genv.get_obs(state, gparams).astype(jnp.float32)

    def dist(p, obs):
        return parts.policy(p.actor, p.obs_norm, obs)

    def sample_pi(p, key, obs):
        mean, log_std = dist(p, obs)
        return sample_tanh_gaussian(key, mean, log_std)[0]

    def log_pi(p, obs, action):
        mean, log_std = dist(p, obs)
        return tanh_gaussian_log_prob(action, mean, log_std)

    def q_of(p, obs, action):
        q = parts.q_values(p.critic, p.obs_norm, obs, action)
        return jnp.min(q, axis=-1) if reduce == "min" else jnp.mean(q, axis=-1)

    def entropy(mean, log_std, key):
        """``H(pi(.|s)) = H(N(mean, std)) + E_u log(1 - tanh(u)^2)``, the last by m samples."""
        u = mean + jnp.exp(log_std) * jax.random.normal(key, (m,) + mean.shape)
        return jnp.sum(log_std + half_log_2pi_e) + jnp.mean(jnp.sum(_tanh_log_det(u), axis=-1))

    def state_bonus(p, key, obs):
        mean, log_std = dist(p, obs)
        return p.alpha * entropy(mean, log_std, key)

    def value(p, key, obs):
        mean, log_std = dist(p, obs)
        k_a, k_h = jax.random.split(key)
        a = jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(k_a, (m,) + mean.shape))
        v = jnp.mean(q_of(p, jnp.broadcast_to(obs, (m,) + obs.shape), a))
        return v + p.alpha * entropy(mean, log_std, k_h) if soft else v

    return AnalysisModel(sim_step=sim_step, obs_of=obs_of, sample_pi=sample_pi, value=value,
                         log_pi=log_pi, gamma=float(config.gamma),
                         name="sac" if soft else "sac-hard",
                         state_bonus=state_bonus if soft else None)
