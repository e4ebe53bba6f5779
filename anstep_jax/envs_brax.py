"""brax environments on the MJX backend behind the :class:`anstep_jax.envs.Env` protocol.

``make(name)`` builds ``brax.envs.get_environment(name, backend="mjx")`` (brax 0.14 defaults to the
``generalized`` pipeline; MJX is the maintained one) and wraps it in a small single-environment
adapter that does what brax's ``EpisodeWrapper`` + ``AutoResetWrapper`` do, with two differences:

* **Fresh resets.**  brax's ``AutoResetWrapper`` resets every finished episode to one cached first
  state (``info['first_pipeline_state']``), so all episodes of a lane start identically.  Here a
  finished episode restarts from ``env.reset(key)`` with the step's fresh key: a new random
  initial state every time, as in Gym.
* **Explicit episode ends.**  ``terminated`` is the task's own ``done`` (e.g. hopper falling);
  ``truncated`` is our time limit (``episode_length`` steps) when the task did not terminate on
  the same step (brax ``info['truncation']`` semantics).  ``final_obs`` is the observation the
  ending step produced (what a truncated transition bootstraps from); ``obs`` is the first
  observation of the next episode.

Reset cost under ``vmap``: a per-env ``lax.cond`` becomes a ``select`` once vmapped, so the reset
(key split, initial-state noise and one ``mjx.forward``) runs for every env on every step and is
then discarded where no episode ended.  An MJX step is ``n_frames`` (4-5) full physics steps, a
reset one forward pass, so this costs a fraction of a step; ``benchmarks/bench_sac.py`` measures
it (the "adapter vs raw brax step" rows).

``swimmer``: brax 0.14.2's ``swimmer`` only supports the ``generalized`` pipeline (broken on new
jax), so ``make("swimmer")`` builds our own MJX port of Gym's ``Swimmer-v3`` (:class:`GymSwimmer`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from anstep_jax.envs import Env, EnvStep

# Gym's swimmer.xml (Swimmer-v3), without the floor, lights and materials (render-only; the floor
# has no collision pairs with the swimmer) and without the removed ``collision="predefined"``.
SWIMMER_XML = """
<mujoco model="swimmer">
  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>
  <option density="4000" integrator="RK4" timestep="0.01" viscosity="0.1"/>
  <default>
    <geom conaffinity="0" condim="3" contype="0" rgba="0.8 0.6 .4 1"/>
    <joint armature="0.1"/>
  </default>
  <worldbody>
    <body name="torso" pos="0 0 0">
      <geom density="1000" fromto="1.5 0 0 0.5 0 0" size="0.1" type="capsule"/>
      <joint axis="1 0 0" name="slider1" pos="0 0 0" type="slide"/>
      <joint axis="0 1 0" name="slider2" pos="0 0 0" type="slide"/>
      <joint axis="0 0 1" name="free_body_rot" pos="0 0 0" type="hinge"/>
      <body name="mid" pos="0.5 0 0">
        <geom density="1000" fromto="0 0 0 -1 0 0" size="0.1" type="capsule"/>
        <joint axis="0 0 1" limited="true" name="motor1_rot" pos="0 0 0" range="-100 100" type="hinge"/>
        <body name="back" pos="-1 0 0">
          <geom density="1000" fromto="0 0 0 -1 0 0" size="0.1" type="capsule"/>
          <joint axis="0 0 1" limited="true" name="motor2_rot" pos="0 0 0" range="-100 100" type="hinge"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="150.0" joint="motor1_rot"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="150.0" joint="motor2_rot"/>
  </actuator>
</mujoco>
"""


def _import_mjx_quietly() -> None:
    """Import ``mujoco.mjx`` (which brax's MJX pipeline loads) without the "Failed to import warp"
    and "Failed to import mujoco_warp" lines it prints on stdout where the optional Warp backend is
    absent (we use MJX's JAX backend); anything else it prints is passed on."""
    import contextlib
    import io
    import sys

    if "mujoco.mjx" in sys.modules:
        return
    held = io.StringIO()
    try:
        with contextlib.redirect_stdout(held):
            import mujoco.mjx  # noqa: F401
    finally:  # what it printed reaches the user even if the import fails
        for line in held.getvalue().splitlines():
            if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
                print(line)


def _gym_swimmer_cls():
    _import_mjx_quietly()
    from brax.envs.base import PipelineEnv, State
    from brax.io import mjcf

    class GymSwimmer(PipelineEnv):
        """Gym ``Swimmer-v3`` on MJX: 3 capsule links, 2 actuated hinges, viscous fluid.

        ``frame_skip = 4`` (dt = 0.04), RK4.  Reward ``forward_reward_weight * x_velocity -
        ctrl_cost_weight * |a|^2`` with ``x_velocity`` the finite-difference velocity of the front
        tip (qpos[0]); observation ``qpos[2:]`` (3 angles) and ``qvel`` (5); reset noise uniform
        in ``[-0.1, 0.1]`` on qpos and qvel.  Never terminates (1000-step time limit outside).
        """

        def __init__(self, forward_reward_weight=1.0, ctrl_cost_weight=1e-4,
                     reset_noise_scale=0.1, backend="mjx", n_frames=4, **kwargs):
            sys = mjcf.loads(SWIMMER_XML)
            super().__init__(sys=sys, backend=backend, n_frames=n_frames, **kwargs)
            self._forward_reward_weight = forward_reward_weight
            self._ctrl_cost_weight = ctrl_cost_weight
            self._reset_noise_scale = reset_noise_scale

        def reset(self, rng):
            rng1, rng2 = jax.random.split(rng)
            s = self._reset_noise_scale
            qpos = self.sys.init_q + jax.random.uniform(rng1, (self.sys.q_size(),), minval=-s, maxval=s)
            qvel = jax.random.uniform(rng2, (self.sys.qd_size(),), minval=-s, maxval=s)
            ps = self.pipeline_init(qpos, qvel)
            zero = jnp.zeros(())
            metrics = dict(x_velocity=zero, reward_fwd=zero, reward_ctrl=zero)
            return State(ps, self._obs(ps), zero, zero, metrics)

        def step(self, state, action):
            ps0 = state.pipeline_state
            ps = self.pipeline_step(ps0, action)
            x_velocity = (ps.q[0] - ps0.q[0]) / self.dt
            fwd = self._forward_reward_weight * x_velocity
            ctrl = self._ctrl_cost_weight * jnp.sum(jnp.square(action))
            metrics = dict(x_velocity=x_velocity, reward_fwd=fwd, reward_ctrl=-ctrl)
            return state.replace(pipeline_state=ps, obs=self._obs(ps), reward=fwd - ctrl,
                                 metrics=metrics)

        @staticmethod
        def _obs(ps):
            return jnp.concatenate([ps.q[2:], ps.qd])

    return GymSwimmer


@struct.dataclass
class BraxAdapterState:
    inner: Any  # brax.envs.base.State of the current episode
    t: jax.Array  # int32 steps taken in the current episode
    next_start: Any = None  # reset_pool only: brax State the next episode starts from
    next_start_fresh: Any = None  # reset_pool only: bool, next_start not used yet


def make_brax_env(name: str, **kw):
    """The raw brax env (MJX backend) for ``name``; ``swimmer`` is :class:`GymSwimmer`."""
    if name == "swimmer":
        return _gym_swimmer_cls()(**kw)
    _import_mjx_quietly()
    import brax.envs

    kw.setdefault("backend", "mjx")
    return brax.envs.get_environment(name, **kw)


def make(name: str, episode_length: int = 1000, reset_pool: bool = False, **kw) -> Env:
    """Adapter over the brax task ``name`` on MJX with fresh auto-resets and a time limit.

    ``reset_pool=False``: a finished episode restarts from ``env.reset(key)`` computed in that very
    step (under ``vmap`` the reset's physics then runs for every env on every step).
    ``reset_pool=True``: each env keeps the initial state of its next episode, drawn fresh by
    ``Env.refresh_starts`` (which the agent calls every K steps); ``step`` only swaps it in.  An
    env whose episode ends twice between two refreshes starts the second episode from the same
    initial state as the first (only possible for episodes shorter than K steps).
    """
    if episode_length < 1:
        raise ValueError(f"episode_length must be >= 1, got {episode_length}")
    benv = make_brax_env(name, **kw)
    act_dim = int(benv.action_size)

    def _reset_once(key):
        if not reset_pool:
            inner = benv.reset(key)
            return inner.obs, BraxAdapterState(inner=inner, t=jnp.int32(0))
        k_now, k_next = jax.random.split(key)
        inner = benv.reset(k_now)
        return inner.obs, BraxAdapterState(inner=inner, t=jnp.int32(0), next_start=benv.reset(k_next),
                                           next_start_fresh=jnp.bool_(True))

    def refresh_starts(key, state: BraxAdapterState) -> BraxAdapterState:
        fresh = benv.reset(key)
        keep = state.next_start_fresh
        next_start = jax.tree.map(lambda old, new: jnp.where(keep, old, new), state.next_start, fresh)
        return state.replace(next_start=next_start, next_start_fresh=jnp.bool_(True))

    def step(key, state: BraxAdapterState, action):
        action = jnp.clip(action, -1.0, 1.0)
        nxt = benv.step(state.inner, action)
        t = state.t + 1
        terminated = nxt.done > 0.5
        truncated = (t >= episode_length) & ~terminated
        ended = terminated | truncated
        fresh = state.next_start if reset_pool else benv.reset(key)
        # Select only what the physics continues from; keep the ending step's metrics/info.
        pipeline_state = jax.tree.map(lambda a, b: jnp.where(ended, a, b),
                                      fresh.pipeline_state, nxt.pipeline_state)
        obs = jnp.where(ended, fresh.obs, nxt.obs)
        inner = nxt.replace(pipeline_state=pipeline_state, obs=obs,
                            done=jnp.zeros_like(nxt.done))
        new_state = BraxAdapterState(inner=inner, t=jnp.where(ended, 0, t).astype(jnp.int32))
        if reset_pool:
            new_state = new_state.replace(next_start=state.next_start,
                                          next_start_fresh=state.next_start_fresh & ~ended)
        return new_state, EnvStep(
            obs=obs,
            reward=jnp.asarray(nxt.reward, jnp.float32),
            terminated=terminated,
            truncated=truncated,
            final_obs=nxt.obs,
        )

    return Env(
        name=name,
        obs_shape=tuple(jax.eval_shape(benv.reset, jax.random.PRNGKey(0)).obs.shape),
        discrete=False,
        num_actions=act_dim,
        action_low=-1.0,
        action_high=1.0,
        max_episode_steps=int(episode_length),
        reset=_reset_once,
        step=step,
        obs_storage_dtype=jnp.float32,
        family="brax",
        refresh_starts=refresh_starts if reset_pool else None,
    )
