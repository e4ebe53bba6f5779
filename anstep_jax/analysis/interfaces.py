"""Agent adapters: how the analysis sees each agent (:class:`AnalysisModel`) and its state.

``tabular_model(config)`` covers :mod:`anstep_jax.agents.tabular`; ``sac_model(config)`` covers
:mod:`anstep_jax.agents.sac` (its ``analysis_model`` hook; the trained state must come from a
config with ``store_env_state=True``); :func:`sac_available` says whether the hook exists.
"""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp

from anstep_jax.analysis.groundtruth import AnalysisModel


def tabular_model(config) -> AnalysisModel:
    """The tabular agent: params are the table ``q`` [S, A]; pi is ``target_epsilon``-greedy."""
    from anstep_jax.agents import tabular

    table = tabular.PendulumTable(config)
    sim = tabular.make_sim_step(config)

    def sim_step(key, state, action):
        obs, nxt, reward = sim(key, state, action)
        return obs, nxt, reward, jnp.bool_(False)

    def obs_of(state):
        return jnp.array([jnp.cos(state.theta), jnp.sin(state.theta), state.theta_dot]).squeeze()

    eps, num_actions = float(config.target_epsilon), int(config.num_actions)

    def sample_pi(q, key, obs):
        # epsilon-greedy from one uniform: u < eps picks action floor(u / eps * A) uniformly.
        u = jax.random.uniform(key)
        greedy = jnp.argmax(table.q_values(q, obs), axis=-1)
        explore = jnp.minimum((u / max(eps, 1e-12) * num_actions).astype(jnp.int32), num_actions - 1)
        return jnp.where(u < eps, explore, greedy).astype(jnp.int32)

    def value(q, key, obs):
        del key
        return table.value(q, obs)

    def log_pi(q, obs, action):
        return jnp.log(table.pi_probs(q, obs)[action])

    return AnalysisModel(sim_step=sim_step, obs_of=obs_of, sample_pi=sample_pi, value=value,
                         log_pi=log_pi, gamma=float(config.gamma), name="tabular")


def tabular_params(state):
    """The parameters the tabular model needs from a ``TabularState``."""
    return state.q


def sac_available() -> bool:
    """Whether :mod:`anstep_jax.agents.sac` exists and exposes the hooks the analysis needs
    (``SACConfig``, ``make_trainer`` and ``analysis_model(config)``)."""
    try:
        mod = importlib.import_module("anstep_jax.agents.sac")
    except Exception:  # noqa: BLE001 - any import failure means "not available"
        return False
    return all(hasattr(mod, n) for n in ("SACConfig", "make_trainer", "analysis_model"))


def sac_model(config, **kwargs) -> AnalysisModel:
    """SAC's adapter, provided by the SAC module itself as ``analysis_model(config)`` (soft
    returns, min of the twin target critics by default; ``kwargs`` pass ``soft``, ``reduce``,
    ``value_samples``: see :func:`anstep_jax.agents.sac.analysis_model`)."""
    mod = importlib.import_module("anstep_jax.agents.sac")
    return mod.analysis_model(config, **kwargs)


def sac_params(state, critic: str = "target"):
    """The parameters SAC's model needs from a ``SACState`` (actor, the bootstrap critic, the
    observation normaliser, alpha)."""
    mod = importlib.import_module("anstep_jax.agents.sac")
    return mod.analysis_params(state, critic)
