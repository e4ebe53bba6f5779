"""Flax modules for the agents: Q networks for DQN, actor and twin critics for SAC."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    hidden: Sequence[int] = (256, 256)
    out: int = 1
    activation: str = "relu"

    @nn.compact
    def __call__(self, x):
        act = getattr(nn, self.activation)
        for h in self.hidden:
            x = act(nn.Dense(h)(x))
        return nn.Dense(self.out)(x)


class QNetworkFlatMLP(nn.Module):
    """An MLP on observations flattened over their last ``obs_ndim`` axes."""

    num_actions: int
    obs_ndim: int = 1
    hidden: Sequence[int] = (120, 84)

    @nn.compact
    def __call__(self, obs):
        x = flatten_obs(obs.astype(jnp.float32), self.obs_ndim)
        return MLP(hidden=self.hidden, out=self.num_actions)(x)


class Conv3x3Matmul(nn.Module):
    """A 3x3, stride-1, VALID convolution computed as one matmul of the image's 3x3 patches with
    the kernel.  Same parameters (``kernel`` [3, 3, C, F], ``bias`` [F]), initialisation and
    outputs as ``nn.Conv(F, (3, 3), padding="VALID")``; under ``vmap`` over parameters (seeds,
    variants) it becomes a batched matmul, where ``lax.conv`` becomes a grouped convolution."""

    features: int

    @nn.compact
    def __call__(self, x):
        """``x``: float, or ``uint8`` planes whose patches are built in ``uint8`` (a quarter of the
        f32 patches' bytes) and converted to f32 only as the matmul reads them; exact, since every
        ``uint8`` value is an f32 (``conv_impl=matmul_narrow``)."""
        c = x.shape[-1]
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (3, 3, c, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        h, w = x.shape[-3] - 2, x.shape[-2] - 2
        patches = jnp.concatenate([x[..., i:i + h, j:j + w, :] for i in range(3) for j in range(3)],
                                  axis=-1)  # [..., h, w, 9C] in (row, column, channel) order
        return patches.astype(jnp.float32) @ kernel.reshape(9 * c, self.features) + bias


class QNetworkMinAtar(nn.Module):
    """MinAtar Q network of Young & Tian (2019): one 3x3 conv with 16 filters, then 128 units.
    ``conv_impl``: ``xla`` (``lax.conv``), ``matmul`` (:class:`Conv3x3Matmul`; same parameters
    and outputs) or ``matmul_narrow`` (the same, with boolean or ``uint8`` observations' patches
    built in ``uint8``: the same values and outputs, fewer bytes written and read; float
    observations take the ``matmul`` path)."""

    num_actions: int
    filters: int = 16
    hidden: int = 128
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, obs):
        narrow = self.conv_impl == "matmul_narrow" and (obs.dtype == jnp.bool_ or obs.dtype == jnp.uint8)
        x = obs.astype(jnp.uint8 if narrow else jnp.float32)
        lead = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:])
        if self.conv_impl in ("matmul", "matmul_narrow"):
            conv = Conv3x3Matmul(self.filters, name="Conv_0")
        elif self.conv_impl == "xla":
            conv = nn.Conv(self.filters, (3, 3), strides=1, padding="VALID", name="Conv_0")
        else:
            raise ValueError(f"conv_impl must be 'xla', 'matmul' or 'matmul_narrow', got {self.conv_impl!r}")
        x = nn.relu(conv(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(self.hidden)(x))
        x = nn.Dense(self.num_actions)(x)
        return x.reshape(lead + (self.num_actions,))


def make_q_network(env, kind: str = "auto", conv_impl: str = "xla") -> nn.Module:
    """The Q network for an env adapter: ``conv`` (MinAtar planes), ``mlp`` (flattened obs), or
    ``auto`` (conv for image-shaped observations, MLP otherwise); ``conv_impl`` as in
    :class:`QNetworkMinAtar`."""
    if kind == "conv" or (kind == "auto" and len(env.obs_shape) == 3):
        if len(env.obs_shape) != 3:
            raise ValueError(f"a conv Q network needs [H, W, C] observations, got {env.obs_shape}")
        return QNetworkMinAtar(num_actions=env.num_actions, conv_impl=conv_impl)
    return QNetworkFlatMLP(num_actions=env.num_actions, obs_ndim=len(env.obs_shape))


def flatten_obs(obs: jax.Array, obs_ndim: int) -> jax.Array:
    """Merge the trailing ``obs_ndim`` observation axes into one feature axis."""
    return obs.reshape(obs.shape[: obs.ndim - obs_ndim] + (-1,))


# ------------------------------------------------------------------------------------------ SAC
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class TanhGaussianActor(nn.Module):
    """SAC policy head (Haarnoja et al. 2018): ``mean, log_std`` of a Gaussian over the pre-tanh
    action ``u``; the action is ``a = tanh(u)`` in ``[-1, 1]^d``.  ``log_std`` is squashed smoothly
    into ``[LOG_STD_MIN, LOG_STD_MAX]``.  Inputs are (already normalised) flat observations."""

    action_dim: int
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        x = MLP(hidden=self.hidden, out=2 * self.action_dim)(obs.astype(jnp.float32))
        mean, raw = jnp.split(x, 2, axis=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw) + 1.0)
        return mean, log_std


class DenseParams(nn.Module):
    """The parameters of an ``nn.Dense(features)`` on ``in_features`` inputs, created as
    ``nn.Dense`` creates them (same names, order and initialisers, hence the same values for the
    same key), returned as ``(kernel, bias)`` rather than applied."""

    features: int

    @nn.compact
    def __call__(self, in_features: int):
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (in_features, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return kernel, bias


class MLPParams(nn.Module):
    """The parameters of ``MLP(hidden, out)`` (``Dense_0``, ``Dense_1``, ...), as a list of
    ``(kernel, bias)``: the same tree and values as ``MLP`` creates."""

    hidden: Sequence[int] = (256, 256)
    out: int = 1

    @nn.compact
    def __call__(self, in_features: int):
        layers = []
        for j, h in enumerate(tuple(self.hidden) + (self.out,)):
            layers.append(DenseParams(h, name=f"Dense_{j}")(in_features))
            in_features = h
        return layers


class TwinQNetwork(nn.Module):
    """Two independent critics ``Q_i(s, a)``, ``i = 1, 2``; returns ``[..., 2]``.

    The parameters are those of ``num_critics`` separate ``MLP(hidden, out=1)`` named ``q0``,
    ``q1``, ... (``params['q0']['Dense_0']['kernel']``, ...; the same tree and, for the same key,
    the same values as a list of ``MLP`` modules), but the critics run as one ensemble: the first
    layer of all critics is one matmul of the shared input with their kernels side by side, every
    later layer one batched matmul over the critic axis.  The outputs are those of the separate
    MLPs (up to float summation order), with one matrix product per layer instead of one per layer
    and critic, in the forward pass and in its gradients: on a GPU, where an update of these small
    networks is latency-bound, one kernel where there were ``num_critics``."""

    hidden: Sequence[int] = (256, 256)
    num_critics: int = 2

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs.astype(jnp.float32), action.astype(jnp.float32)], axis=-1)
        critics = [MLPParams(self.hidden, out=1, name=f"q{i}")(x.shape[-1])
                   for i in range(self.num_critics)]
        c, lead = self.num_critics, x.shape[:-1]
        # Layer 0: the input is shared, so one matmul with the kernels side by side [in, C * h0].
        k0 = jnp.concatenate([layers[0][0] for layers in critics], axis=-1)
        b0 = jnp.concatenate([layers[0][1] for layers in critics], axis=-1)
        h = nn.relu(x @ k0 + b0)  # [..., C * h0]
        h = jnp.moveaxis(h.reshape(lead + (c, -1)), -2, 0)  # [C, ..., h0]
        depth = len(critics[0])
        for j in range(1, depth):
            k = jnp.stack([layers[j][0] for layers in critics])  # [C, in, out]
            b = jnp.stack([layers[j][1] for layers in critics])  # [C, out]
            h = jnp.einsum("c...i,cio->c...o", h, k) + b.reshape((c,) + (1,) * len(lead) + b.shape[1:])
            if j < depth - 1:
                h = nn.relu(h)
        return jnp.moveaxis(h[..., 0], 0, -1)  # [..., C]
