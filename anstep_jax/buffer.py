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

Compact replay (``init(..., compact_next_obs=True, time_limit=L)``): ``next_obs`` is then not
stored per slot, which halves the replay of an agent whose memory is its observations.  A step's
next observation is the next slot's ``obs`` except at three places: a truncated step (the final
observation of the episode, kept in a per-lane ring of ``ceil(capacity / L)`` entries: a lane
truncates at most once per ``L`` steps, so no entry is overwritten while its slot is live), the
newest step of each lane (its next observation is not written yet, kept per lane), and a terminal
step (its next slot holds the next episode's first observation, returned as is: every target
multiplies a terminal step's bootstrap by a zero discount, so only its finiteness matters).  Reads
(``gather``, ``gather_window``, ``gather_bootstrap``) of ``"next_obs"`` return the same values as
the stored layout at every written non-terminal step.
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
      final_obs: compact replay only (else None): ``[num_lanes, ring, ...]`` final observations of
        truncated steps, a ring per lane.
      final_index: compact only, ``[num_lanes, capacity_per_lane]`` int32, the ring entry of each
        slot's final observation (read only where the slot is truncated).
      final_count: compact only, ``[num_lanes]`` int32, the ring entry the next truncation writes.
      final_slot: compact only, ``[num_lanes, ring]`` int32, the slot whose truncation wrote each
        entry (-1: none yet); a read whose entry another slot has since taken is NaN.
      head_next_obs: compact only, ``[num_lanes, ...]`` ``next_obs`` of each lane's newest step.
    """

    data: dict[str, Array]
    insert_step: Array
    pos: Array
    size: Array
    final_obs: Array | None = None
    final_index: Array | None = None
    final_count: Array | None = None
    final_slot: Array | None = None
    head_next_obs: Array | None = None

    @property
    def compact(self) -> bool:
        """True when ``next_obs`` is derived rather than stored (see the module docstring)."""
        return self.head_next_obs is not None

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


def _expand(mask: Array, like: Array) -> Array:
    """``mask`` with trailing unit axes, to select between arrays shaped like ``like``."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - mask.ndim))


def _take_lane(x: Array, lane: Array) -> Array:
    """``x[lane]`` of per-lane storage ``[num_lanes, ...]``, its index materialised (see _take)."""
    return x[jax.lax.optimization_barrier(lane)]


def _next_obs(state: BufferState, lane: Array, slot: Array) -> Array:
    """``next_obs`` of ``(lane, slot)`` in a compact buffer (module docstring): the head's stored
    next observation at each lane's newest slot, the ring's final observation at a truncated slot,
    the next slot's ``obs`` elsewhere (at a terminal slot, the next episode's first)."""
    capacity = state.capacity
    lane, slot = jnp.broadcast_arrays(lane, slot)
    following = _take(state.data["obs"], lane, jnp.where(slot + 1 >= capacity, 0, slot + 1))
    truncated = _take(state.data["truncated"], lane, slot).astype(bool)
    entry = _take(state.final_index, lane, slot)
    final = _take(state.final_obs, lane, entry)
    if jnp.issubdtype(final.dtype, jnp.floating):
        # The ring is sized so that no entry is reused while its slot is live; should a
        # truncation ever come sooner than time_limit steps after the last, the reused entry reads
        # NaN (and stops a trainer as a non-finite loss) rather than another episode's final obs.
        stale = _take(state.final_slot, lane, entry) != slot
        final = jnp.where(_expand(stale, final), jnp.nan, final)
    newest = slot == (state.pos - 1) % capacity
    head = _take_lane(state.head_next_obs, lane)
    return jnp.where(_expand(newest, head), head,
                     jnp.where(_expand(truncated, final), final, following))


def _read(state: BufferState, name: str, lane: Array, slot: Array) -> Any:
    """Field ``name`` at ``(lane, slot)`` (broadcast), derived for ``next_obs`` when compact."""
    if name == "next_obs" and state.compact:
        return _next_obs(state, lane, slot)
    if name not in state.data:
        raise KeyError(f"the buffer has no field {name!r}; it has {sorted(state.data)}")
    return jax.tree.map(lambda x: _take(x, lane, slot), state.data[name])


def _wrap(raw: Array, capacity: int, window: int) -> Array:
    """``raw mod capacity`` for ``raw = start + k`` with ``0 <= start < capacity``, ``k < window``:
    one compare-and-subtract where ``window <= capacity + 1`` (the usual case), else ``%``."""
    if window <= capacity + 1:
        return jnp.where(raw >= capacity, raw - capacity, raw)
    return raw % capacity


def ring_entries(capacity_per_lane: int, time_limit: int) -> int:
    """Final-observation ring entries per lane of a compact buffer: ``ceil(capacity / L)``.

    A lane truncates at most once every ``L`` steps, so the ring reuses an entry ``F`` truncations,
    at least ``F * L >= capacity`` steps, after writing it: by then (at the latest in the same add)
    the slot it belonged to has been overwritten."""
    return max(1, -(-capacity_per_lane // time_limit))


def init(example: dict[str, Any], num_lanes: int, capacity_per_lane: int,
         compact_next_obs: bool = False, time_limit: int | None = None) -> BufferState:
    """Allocate an empty buffer shaped after one *unbatched* transition ``example``.

    ``compact_next_obs=True`` keeps no per-slot ``next_obs`` (module docstring); it needs
    ``time_limit``, the fewest steps between two truncations of one lane (the env's time limit):
    every truncation the buffer is given must be a time-limit one."""
    missing = [f for f in REQUIRED_FIELDS if f not in example]
    if missing:
        raise ValueError(f"buffer transition lacks required fields {missing}")
    if num_lanes < 1 or capacity_per_lane < 1:
        raise ValueError(
            f"buffer needs num_lanes >= 1 and capacity_per_lane >= 1, got {num_lanes}, "
            f"{capacity_per_lane}"
        )

    def zeros(x, *lead):
        x = jnp.asarray(x)
        return jnp.zeros(lead + x.shape, x.dtype)

    stored = dict(example)
    compact = {}
    if compact_next_obs:
        if time_limit is None or int(time_limit) < 1:
            raise ValueError(f"compact_next_obs needs time_limit >= 1 (the env's time limit in "
                             f"steps), got {time_limit}")
        if "obs" not in example or "next_obs" not in example:
            raise ValueError("compact_next_obs needs transitions with both obs and next_obs")
        obs, next_obs = jnp.asarray(example["obs"]), jnp.asarray(stored.pop("next_obs"))
        if (obs.shape, obs.dtype) != (next_obs.shape, next_obs.dtype):
            raise ValueError(f"compact_next_obs needs obs and next_obs alike, got "
                             f"{obs.shape} {obs.dtype} and {next_obs.shape} {next_obs.dtype}")
        ring = ring_entries(capacity_per_lane, int(time_limit))
        compact = dict(
            final_obs=zeros(obs, num_lanes, ring),
            final_index=jnp.zeros((num_lanes, capacity_per_lane), jnp.int32),
            final_count=jnp.zeros((num_lanes,), jnp.int32),
            final_slot=jnp.full((num_lanes, ring), -1, jnp.int32),
            head_next_obs=zeros(obs, num_lanes),
        )
    return BufferState(
        data=jax.tree.map(lambda x: zeros(x, num_lanes, capacity_per_lane), stored),
        insert_step=jnp.zeros((num_lanes, capacity_per_lane), jnp.int32),
        pos=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
        **compact,
    )


def add(state: BufferState, transition: dict[str, Any], update_count: Array,
        advance: Array | bool = True) -> BufferState:
    """Write one step of every lane at the write head and stamp it with ``update_count``.

    ``transition`` holds arrays with a leading lane axis ``[num_lanes, ...]`` matching ``init``.
    ``advance`` (a bool, may be traced): ``False`` makes the add a no-op without a conditional:
    the slot at the write head is rewritten with what it holds, and the head and size stay. The
    storage is still updated in place; the price is reading one step of every lane.

    A compact buffer takes the same transitions (with ``next_obs``): it keeps ``next_obs`` as the
    lane's head next observation and, at a truncated step, in the lane's final-observation ring.
    """
    if state.compact:
        if "next_obs" not in transition:
            raise ValueError("a compact buffer's add needs the transition's next_obs")
        transition = dict(transition)
        next_obs = transition.pop("next_obs")
        state = _add_next_obs(state, next_obs, transition["truncated"], advance)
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


def _add_next_obs(state: BufferState, next_obs: Array, truncated: Array,
                  advance: Array | bool) -> BufferState:
    """The compact buffer's part of :func:`add` (before the head moves): the head next
    observations, and at truncated lanes a ring entry whose index the write-head slot records."""
    next_obs = jnp.asarray(next_obs, state.head_next_obs.dtype)
    chex.assert_shape(next_obs, state.head_next_obs.shape)
    lanes = jnp.arange(state.num_lanes)
    count = state.final_count
    advance = jnp.asarray(advance, bool)
    write = jnp.asarray(truncated).astype(bool) & advance
    old = state.final_obs[lanes, count]
    final_obs = state.final_obs.at[lanes, count].set(jnp.where(_expand(write, old), next_obs, old))
    keep_index = jax.lax.dynamic_index_in_dim(state.final_index, state.pos, axis=1, keepdims=False)
    index = jnp.where(advance, count, keep_index)
    ring = state.final_obs.shape[1]
    owner = state.final_slot[lanes, count]
    final_slot = state.final_slot.at[lanes, count].set(jnp.where(write, state.pos, owner))
    return state.replace(
        final_obs=final_obs,
        final_slot=final_slot,
        final_index=jax.lax.dynamic_update_index_in_dim(state.final_index, index, state.pos, axis=1),
        final_count=jnp.where(write, jnp.where(count + 1 >= ring, 0, count + 1), count),
        head_next_obs=jnp.where(advance, next_obs, state.head_next_obs),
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
    if n_max is None and decay is not None:
        raise ValueError("decay was given without n_max: pass n_max too (Eq. 7 needs both), or "
                         "neither for n = the whole window up to the episode end")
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
    return _read(state, name, win.lane, slot)


def gather_bootstrap(state: BufferState, win: Window, name: str = "next_obs") -> Any:
    """``next_obs`` at step ``n - 1``: the observation ``s_{t+n}`` to bootstrap from, ``[B, ...]``."""
    return gather(state, win, name, win.n - 1)


def gather_window(state: BufferState, win: Window, name: str) -> Any:
    """Field ``name`` over the whole window, ``[B, T, ...]`` (Retrace needs obs and actions)."""
    return _read(state, name, win.lane[:, None], win.slot)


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
