"""A fixed-shape circular buffer of trajectories whose transitions carry policy-age stamps.

Storage is laid out per environment lane, ``[num_lanes, capacity_per_lane, ...]``, so the steps of
one lane's trajectory are consecutive in memory and a window of ``T`` steps from a start slot is a
contiguous (modulo wrap-around) slice.  :func:`add` writes one step of every lane at the write head
with a dynamic-update-slice (in place under ``jit`` with donation or inside ``lax.scan``; its cost
does not grow with capacity).  :func:`sample` draws start slots uniformly over everything written
and returns windows with the masks that keep a target inside one episode and behind the write head.

A transition is a dict of arrays.  Required fields: ``reward``, ``terminated``, ``truncated``
(float or bool).  Conventional fields used by the agents: ``obs`` (s_t), ``action`` (a_t),
``next_obs`` (the true s_{t+1}: the final observation of the episode where it ended, never the
next episode's first), ``log_mu`` (behaviour log-probability of ``action``, for Retrace and the
policy-age analysis), and optionally ``env_state`` for ground-truth rollouts.  Each add stamps every
lane's transition with the learner update counter at insertion (``insert_step``, paper Sec. 5).
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from anstep_jax import targets as targets_lib

Array = jax.Array
REQUIRED_FIELDS = ("reward", "terminated", "truncated")


@struct.dataclass
class BufferState:
    """Pytree state of the buffer.

    Attributes:
      data: dict of arrays ``[num_lanes, capacity_per_lane, ...]``.
      insert_step: ``[num_lanes, capacity_per_lane]`` int32 learner update counter at insertion.
      pos: int32 scalar, the write head (next slot to write, the same for all lanes).
      size: int32 scalar, how many slots per lane hold data (``<= capacity_per_lane``).
    """

    data: dict[str, Array]
    insert_step: Array
    pos: Array
    size: Array

    @property
    def num_lanes(self) -> int:
        return self.insert_step.shape[0]

    @property
    def capacity(self) -> int:
        """Slots per lane."""
        return self.insert_step.shape[1]


@struct.dataclass
class Window:
    """A batch of sampled windows (``B`` samples, ``T`` steps each).

    Attributes:
      lane: [B] lane of each sample.
      slot: [B, T] ring slots ``(start + k) mod capacity``.
      reward, terminated, truncated: [B, T] float32 window fields.
      valid: [B, T] bool, step k is inside the episode and behind the write head.
      max_n: [B] int32, ``sum(valid)``: steps up to and including the first episode end, before
        the write head, at most T.  The largest n the sample can use.
      policy_age: [B] int32, learner updates between insertion of the first transition and now.
      n: [B] int32 effective n (only when ``sample`` was given ``n_max``/``decay``; else max_n).
    """

    lane: Array
    slot: Array
    reward: Array
    terminated: Array
    truncated: Array
    valid: Array
    max_n: Array
    policy_age: Array
    n: Array

    @property
    def start(self) -> Array:
        """[B] slot of the sampled transition itself."""
        return self.slot[:, 0]


def _take(x: Array, lane: Array, slot: Array) -> Array:
    """``x[lane, slot]`` of storage ``[num_lanes, capacity, ...]`` (``lane``, ``slot`` broadcast).

    One 1-D gather at ``lane * capacity + slot`` from the storage flattened by a free reshape,
    rather than a 2-D (lane, slot) gather: half the index data to build and read.  Falls back to
    the 2-D gather where the flat index would overflow int32.

    The index is materialised (``optimization_barrier``) before the gather: otherwise XLA's GPU
    fusion may inline the whole index computation, random draws included, into the gather's
    consumer and recompute it for every element read. It did in the MinAtar program, where the
    bootstrap observations' gather fused into the conv's patch concatenation
    (``[rows, 128, 8, 8, 36]``): one kernel re-ran the threefry hash per element and took 440 us of
    the iteration's 780 (H200, ``benchmarks/profile_program.py``). Values are unchanged.
    """
    lanes, capacity = x.shape[:2]
    if lanes * capacity > jnp.iinfo(jnp.int32).max:
        lane, slot = jax.lax.optimization_barrier(jnp.broadcast_arrays(lane, slot))
        return x[lane, slot]
    flat = jax.lax.optimization_barrier(lane * capacity + slot)
    return x.reshape((lanes * capacity,) + x.shape[2:])[flat]


def _wrap(raw: Array, capacity: int, window: int) -> Array:
    """``raw mod capacity`` for ``raw = start + k`` with ``0 <= start < capacity``, ``k < window``:
    one compare-and-subtract where ``window <= capacity + 1`` (the usual case), else ``%``."""
    if window <= capacity + 1:
        return jnp.where(raw >= capacity, raw - capacity, raw)
    return raw % capacity


def init(example: dict[str, Any], num_lanes: int, capacity_per_lane: int) -> BufferState:
    """Allocate an empty buffer shaped after one *unbatched* transition ``example``."""
    missing = [f for f in REQUIRED_FIELDS if f not in example]
    if missing:
        raise ValueError(f"buffer transition lacks required fields {missing}")
    if num_lanes < 1 or capacity_per_lane < 1:
        raise ValueError(
            f"buffer needs num_lanes >= 1 and capacity_per_lane >= 1, got {num_lanes}, "
            f"{capacity_per_lane}"
        )

    def zeros(x):
        x = jnp.asarray(x)
        return jnp.zeros((num_lanes, capacity_per_lane) + x.shape, x.dtype)

    return BufferState(
        data=jax.tree.map(zeros, example),
        insert_step=jnp.zeros((num_lanes, capacity_per_lane), jnp.int32),
        pos=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def add(state: BufferState, transition: dict[str, Any], update_count: Array,
        advance: Array | bool = True) -> BufferState:
    """Write one step of every lane at the write head and stamp it with ``update_count``.

    ``transition`` holds arrays with a leading lane axis ``[num_lanes, ...]`` matching ``init``.
    ``advance`` (a bool, may be traced): ``False`` makes the add a no-op without a conditional:
    the slot at the write head is rewritten with what it holds, and the head and size stay. The
    storage is still updated in place; the price is reading one step of every lane.
    """
    chex.assert_trees_all_equal_structs(transition, state.data)

    always = advance is True  # the common case: no select in the graph

    def keep_unless_advance(store, x):
        if always:
            return x
        return jnp.where(advance, x, jax.lax.dynamic_index_in_dim(store, state.pos, axis=1,
                                                                  keepdims=False))

    def write(store, x):
        x = jnp.asarray(x, store.dtype)
        chex.assert_shape(x, (store.shape[0],) + store.shape[2:])
        return jax.lax.dynamic_update_index_in_dim(store, keep_unless_advance(store, x), state.pos,
                                                   axis=1)

    data = jax.tree.map(write, state.data, transition)
    stamp = keep_unless_advance(state.insert_step,
                                jnp.full((state.num_lanes,), update_count, jnp.int32))
    insert_step = jax.lax.dynamic_update_index_in_dim(state.insert_step, stamp, state.pos, axis=1)
    capacity = state.capacity
    step = jnp.asarray(advance, jnp.int32)
    return state.replace(
        data=data,
        insert_step=insert_step,
        pos=(state.pos + step) % capacity,
        size=jnp.minimum(state.size + step, capacity),
    )


def sample_draws(key: Array, batch_size: int, num_lanes: int) -> tuple[Array, Array]:
    """The random numbers of one :func:`sample` call: ``(lane [B] int32, u [B] float32 in [0, 1))``.

    They depend on the key and the static sizes only, not on the buffer's contents, so a scan of
    updates can draw those of all its steps in one batched call beforehand
    (``jax.vmap(sample_draws)`` over the step keys: the same numbers) and pass them to
    :func:`sample_drawn`, leaving no random-number kernels inside the loop."""
    key_lane, key_age = jax.random.split(key)
    lane = jax.random.randint(key_lane, (batch_size,), 0, num_lanes)
    u = jax.random.uniform(key_age, (batch_size,))
    return lane, u


def sample(
    state: BufferState,
    key: Array,
    batch_size: int,
    window: int,
    update_count: Array,
    n_max: Array | int | None = None,
    decay: Array | float | None = None,
) -> Window:
    """Draw ``batch_size`` windows of ``window`` steps, start slots uniform over written data.

    A window starting at slot ``t`` of lane ``l`` covers slots ``t, t+1, ... (mod capacity)``.
    Step ``k`` is valid when it lies before the write head (never unwritten or overwritten data)
    and no episode ended (terminated or truncated) at a step before ``k``.  A terminal step is
    valid and ends the window with a zero discount; a truncated step is valid and ends the window,
    and its ``next_obs`` is the final observation of that episode, the one to bootstrap from.

    With ``n_max`` and ``decay`` given, ``Window.n`` is the effective n of each sample,
    ``min(adaptive_n(policy_age, n_max, decay), max_n)`` (paper Algorithm 1 with the episode end
    and the write head clipped in); a fixed n is ``decay = inf``.  Call only once ``size >= 1``.
    ``sample(state, key, B, ...) == sample_drawn(state, *sample_draws(key, B, lanes), ...)``.
    """
    lane, u = sample_draws(key, batch_size, state.num_lanes)
    return sample_drawn(state, lane, u, window, update_count, n_max=n_max, decay=decay)


def sample_drawn(
    state: BufferState,
    lane: Array,
    u: Array,
    window: int,
    update_count: Array,
    n_max: Array | int | None = None,
    decay: Array | float | None = None,
) -> Window:
    """:func:`sample` with its random numbers given (``lane, u`` of :func:`sample_draws`)."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    # Age index 0 is the oldest written slot, size - 1 the newest.
    # floor(u * size) rather than randint with a traced bound: the same distribution (up to
    # float32 resolution, 2^-24 per slot) and far cheaper to compile.
    size = jnp.maximum(state.size, 1)
    age_index = jnp.minimum((u * size.astype(jnp.float32)).astype(jnp.int32), size - 1)
    capacity = state.capacity
    oldest = (state.pos - state.size) % capacity
    start = (oldest + age_index) % capacity
    offsets = jnp.arange(window, dtype=jnp.int32)
    slot = _wrap(start[:, None] + offsets[None, :], capacity, window)
    lane_b = lane[:, None]

    reward = _take(state.data["reward"], lane_b, slot).astype(jnp.float32)
    terminated = _take(state.data["terminated"], lane_b, slot).astype(bool)
    truncated = _take(state.data["truncated"], lane_b, slot).astype(bool)
    # Steps up to and including the first episode end, and only those behind the write head:
    # one min-reduction (k + 1 at episode ends, T elsewhere) instead of a cumulative sum, or an
    # argmax plus an any.
    ended = terminated | truncated
    end_len = jnp.min(jnp.where(ended, offsets[None, :] + 1, window), axis=1)
    head_len = jnp.clip(state.size - age_index, 0, window)
    max_n = jnp.minimum(end_len, head_len).astype(jnp.int32)
    valid = offsets[None, :] < max_n[:, None]
    terminated, truncated = terminated.astype(jnp.float32), truncated.astype(jnp.float32)
    inserted = _take(state.insert_step, lane, start)
    policy_age = (jnp.asarray(update_count, jnp.int32) - inserted).astype(jnp.int32)
    if n_max is not None:
        chosen = targets_lib.adaptive_n(policy_age, n_max, jnp.inf if decay is None else decay)
        n = targets_lib.clip_n(chosen, max_n)
    else:
        n = max_n
    return Window(
        lane=lane,
        slot=slot,
        reward=reward,
        terminated=terminated,
        truncated=truncated,
        valid=valid,
        max_n=max_n,
        policy_age=policy_age,
        n=n,
    )


def gather(state: BufferState, win: Window, name: str, k: Array | int = 0) -> Any:
    """Field ``name`` at step ``k`` ([B] ints or a scalar, in ``[0, T)``) of each window: ``[B, ...]``."""
    k = jnp.broadcast_to(jnp.asarray(k, jnp.int32), win.lane.shape)
    # Slot k of a window is (start + k) mod capacity: computed rather than read back from
    # win.slot, so that the [B, T] slot array need not be materialised for this gather.
    slot = (win.start + k) % state.capacity
    return jax.tree.map(lambda x: _take(x, win.lane, slot), state.data[name])


def gather_bootstrap(state: BufferState, win: Window, name: str = "next_obs") -> Any:
    """``next_obs`` at step ``n - 1``: the observation ``s_{t+n}`` to bootstrap from, ``[B, ...]``."""
    return gather(state, win, name, win.n - 1)


def gather_window(state: BufferState, win: Window, name: str) -> Any:
    """Field ``name`` over the whole window, ``[B, T, ...]`` (Retrace needs obs and actions)."""
    return jax.tree.map(lambda x: _take(x, win.lane[:, None], win.slot), state.data[name])


def nstep_target(state: BufferState, win: Window, gamma: float | Array, bootstrap: Array) -> Array:
    """[B] n-step targets (paper Eq. 1) of sampled windows at each sample's ``win.n``, with
    ``bootstrap`` [B] the value of ``s_{t+n}`` (from :func:`gather_bootstrap`).

    :func:`targets.nstep_return_in_episode`: ``sample`` clips ``n`` to the episode end, so the
    discount of step ``k < n`` is ``gamma^k`` and only the terminal flag at step ``n - 1`` is
    read (a truncation there bootstraps, from the final observation ``gather_bootstrap`` reads).
    Equals ``targets.nstep_return(win.reward, discounts(win, gamma), win.n, bootstrap)``."""
    terminal = gather(state, win, "terminated", win.n - 1)
    return targets_lib.nstep_return_in_episode(win.reward, win.n, bootstrap, gamma, terminal)


def discounts(win: Window, gamma: float | Array) -> Array:
    """[B, T] per-step discounts ``gamma * (1 - terminated)`` for :func:`targets.nstep_return`."""
    return gamma * (1.0 - win.terminated)
