"""A baseline for ``bench_dqn.py``: the algorithm of PureJaxRL's DQN, written here so that it runs
side by side with our trainer in one process (same jax, same device, same moment).

It follows PureJaxRL's ``dqn.py`` at the configuration the DQN issue quotes: ``num_envs``
gymnax environments (auto-reset inside ``env.step``), a flat circular buffer of transitions
with uniform sampling (what flashbax's flat buffer does for it), an MLP (120, 84) on flattened
observations, epsilon annealed linearly 1.0 -> 0.05 over half the run, one Adam update of a
batch of 128 per vector step once ``learning_starts`` env steps are in, the target network
copied every ``target_update_every`` env steps, and the 1-step target
``r + gamma * (1 - done) * max_a Q_target(s', a)`` with ``done = terminated or truncated`` (as
PureJaxRL does). No evaluation inside the run; the mean return of the episodes finished during
the last 10% of training is reported instead.

It is a benchmark baseline only: no policy ages, no windows, no n-step.  Not imported by the
library.
"""

from __future__ import annotations

import flax.linen as nn
import gymnax
import jax
import jax.numpy as jnp
import optax


class QNetwork(nn.Module):
    num_actions: int

    @nn.compact
    def __call__(self, x):
        x = x.reshape((x.shape[0], -1)).astype(jnp.float32)
        x = nn.relu(nn.Dense(120)(x))
        x = nn.relu(nn.Dense(84)(x))
        return nn.Dense(self.num_actions)(x)


def make_train(env_name: str, steps: int, num_envs: int = 10, buffer_size: int = 10_000,
               batch_size: int = 128, lr: float = 2.5e-4, gamma: float = 0.99,
               learning_starts: int = 10_000, target_update_every: int = 500,
               epsilon_start: float = 1.0, epsilon_end: float = 0.05, epsilon_fraction: float = 0.5):
    """``train(key) -> metrics`` for one seed (vmap it for several); one ``lax.scan`` over
    ``steps // num_envs`` vector steps."""
    env, params = gymnax.make(env_name)
    num_actions = env.action_space(params).n
    net = QNetwork(num_actions)
    tx = optax.adam(lr)
    iters = steps // num_envs
    capacity = buffer_size // num_envs  # rows of num_envs transitions
    obs_shape = env.observation_space(params).shape

    def epsilon(t):
        frac = jnp.clip(t / (epsilon_fraction * steps), 0.0, 1.0)
        return epsilon_start + frac * (epsilon_end - epsilon_start)

    def train(key):
        key, k_init, k_reset = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)
        online = net.init(k_init, jnp.zeros((1,) + obs_shape))
        buf = dict(obs=jnp.zeros((capacity, num_envs) + obs_shape, obs.dtype),
                   next_obs=jnp.zeros((capacity, num_envs) + obs_shape, obs.dtype),
                   action=jnp.zeros((capacity, num_envs), jnp.int32),
                   reward=jnp.zeros((capacity, num_envs), jnp.float32),
                   done=jnp.zeros((capacity, num_envs), jnp.float32))
        carry = dict(online=online, target=online, opt=tx.init(online), buf=buf, obs=obs,
                     env_state=env_state, ep_ret=jnp.zeros(num_envs), key=key,
                     ret_sum=jnp.float32(0), ret_count=jnp.float32(0))

        def update(c, key):
            size = jnp.minimum(c["t"] + 1, capacity)
            k_row, k_col = jax.random.split(key)
            rows = jax.random.randint(k_row, (batch_size,), 0, size)
            cols = jax.random.randint(k_col, (batch_size,), 0, num_envs)
            b = jax.tree.map(lambda x: x[rows, cols], c["buf"])
            q_next = net.apply(c["target"], b["next_obs"]).max(axis=-1)
            target = b["reward"] + gamma * (1.0 - b["done"]) * q_next

            def loss_fn(p):
                q = jnp.take_along_axis(net.apply(p, b["obs"]), b["action"][:, None], axis=1)[:, 0]
                return jnp.mean((q - jax.lax.stop_gradient(target)) ** 2)

            grads = jax.grad(loss_fn)(c["online"])
            upd, opt = tx.update(grads, c["opt"], c["online"])
            return dict(c, online=optax.apply_updates(c["online"], upd), opt=opt)

        def step(c, t):
            key, k_eps, k_act, k_step, k_upd = jax.random.split(c["key"], 5)
            env_steps = (t + 1) * num_envs
            greedy = jnp.argmax(net.apply(c["online"], c["obs"]), axis=-1)
            rand = jax.random.randint(k_act, (num_envs,), 0, num_actions)
            explore = jax.random.uniform(k_eps, (num_envs,)) < epsilon(t * num_envs)
            action = jnp.where(explore, rand, greedy)
            next_obs, env_state, reward, terminated, truncated, _ = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(jax.random.split(k_step, num_envs), c["env_state"],
                                                   action, params)
            done = jnp.logical_or(terminated, truncated).astype(jnp.float32)
            row = t % capacity
            buf = jax.tree.map(lambda x, v: x.at[row].set(v), c["buf"],
                               dict(obs=c["obs"], next_obs=next_obs, action=action,
                                    reward=reward.astype(jnp.float32), done=done))
            # next_obs after a done is the reset obs (gymnax auto-resets); (1 - done) masks it out
            ep_ret = c["ep_ret"] + reward
            late = t >= int(0.9 * iters)
            ret_sum = c["ret_sum"] + jnp.where(late, jnp.sum(ep_ret * done), 0.0)
            ret_count = c["ret_count"] + jnp.where(late, jnp.sum(done), 0.0)
            c = dict(c, buf=buf, obs=next_obs, env_state=env_state, ep_ret=ep_ret * (1.0 - done),
                     key=key, ret_sum=ret_sum, ret_count=ret_count, t=t)
            c = jax.lax.cond(env_steps > learning_starts, update, lambda c, k: c, c, k_upd)
            c = jax.lax.cond(env_steps % target_update_every == 0,
                             lambda c: dict(c, target=c["online"]), lambda c: c, c)
            c.pop("t")
            return c, None

        carry, _ = jax.lax.scan(step, carry, jnp.arange(iters))
        return dict(train_return=carry["ret_sum"] / jnp.maximum(carry["ret_count"], 1.0),
                    updates=jnp.int32(max(iters - learning_starts // num_envs, 0)))

    return train
