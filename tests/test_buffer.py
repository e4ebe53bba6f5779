"""Property tests of anstep_jax.buffer against a list-of-lists reference ring buffer."""

from __future__ import annotations

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anstep_jax import buffer, targets
from anstep_jax.agents.common import N_DISTRIBUTION_COLUMNS, TargetParams, n_distribution

try:  # tests/ as a package, or tests/ on sys.path (pytest's default rootdir-less import)
    from tests import reference as ref
except ImportError:  # pragma: no cover
    import reference as ref

SENTINEL = -1e9  # reward of every slot that was never written
SETTINGS = settings(max_examples=25, deadline=None, print_blob=True)
sample_jit = jax.jit(buffer.sample, static_argnames=("batch_size", "window"))
add_jit = jax.jit(buffer.add)


def example():
    """One unbatched transition: every field kind the agents use (bools, ints, vectors)."""
    return {
        "reward": jnp.float32(0.0),
        "terminated": jnp.bool_(False),
        "truncated": jnp.bool_(False),
        "obs": jnp.zeros((2,), jnp.float32),
        "next_obs": jnp.zeros((2,), jnp.float32),
        "action": jnp.int32(0),
        "log_mu": jnp.float32(0.0),
    }


def empty(num_lanes: int, capacity: int) -> buffer.BufferState:
    state = buffer.init(example(), num_lanes, capacity)
    data = dict(state.data, reward=jnp.full_like(state.data["reward"], SENTINEL))
    return state.replace(data=data)


def make_stream(seed, num_lanes, num_adds, p_term, p_trunc):
    """Transitions that name themselves: step i of lane l has reward 10 i + l, obs (i, l),
    next_obs (i + 0.5, l) (the true s_{t+1}, distinct from the next step's obs), random flags and
    a non-decreasing update counter."""
    rng = np.random.default_rng(seed)
    terminated = rng.random((num_adds, num_lanes)) < p_term
    truncated = (rng.random((num_adds, num_lanes)) < p_trunc) & ~terminated
    counters = np.cumsum(rng.choice([0, 1, 2, 7], size=num_adds)).astype(np.int64)
    steps = []
    for i in range(num_adds):
        lanes = np.arange(num_lanes)
        steps.append(
            {
                "reward": (10.0 * i + lanes).astype(np.float32),
                "terminated": terminated[i],
                "truncated": truncated[i],
                "obs": np.stack([np.full(num_lanes, i, np.float32), lanes.astype(np.float32)], -1),
                "next_obs": np.stack(
                    [np.full(num_lanes, i + 0.5, np.float32), lanes.astype(np.float32)], -1
                ),
                "action": (100 * i + lanes).astype(np.int32),
                "log_mu": rng.normal(size=num_lanes).astype(np.float32),
            }
        )
    return steps, counters


def fill(num_lanes, capacity, steps, counters, jit=True):
    state = empty(num_lanes, capacity)
    rb = ref.RefBuffer(num_lanes, capacity)
    for tr, count in zip(steps, counters, strict=True):
        state = (add_jit if jit else buffer.add)(state, tr, int(count))
        rb.add([{k: v[lane] for k, v in tr.items()} for lane in range(num_lanes)], int(count))
    return state, rb


def reference_cells(rb, window, now, n_max=None, decay=None):
    """The reference's answer for every written (lane, slot), as dense [L, C, ...] arrays."""
    shape = (rb.num_lanes, rb.capacity)
    cells = {
        "written": np.zeros(shape, bool),
        "max_n": np.zeros(shape, np.int64),
        "age": np.zeros(shape, np.int64),
        "n": np.zeros(shape, np.int64),
        "n_near_half": np.zeros(shape, bool),
        "action0": np.zeros(shape, np.int64),
        "reward": np.full(shape + (window,), np.nan),
        "terminated": np.zeros(shape + (window,), bool),
        "truncated": np.zeros(shape + (window,), bool),
        "obs": np.full(shape + (window, 2), np.nan),
        "next_obs": np.full(shape + (window, 2), np.nan),
    }
    for lane, slot in rb.written():
        w = rb.window(lane, slot, window, now)
        c = (lane, slot)
        k = w.valid_len
        cells["written"][c] = True
        cells["max_n"][c], cells["age"][c] = k, w.policy_age
        cells["action0"][c] = w.transitions[0]["action"]
        for name in ("reward", "terminated", "truncated", "obs", "next_obs"):
            cells[name][c][:k] = ref.stack([t[name] for t in w.transitions])
        if n_max is None:
            n = k
        else:
            n = min(ref.adaptive_n(w.policy_age, n_max, decay), k)
            cells["n_near_half"][c] = ref.near_half(
                ref.adaptive_n_float(w.policy_age, n_max, decay)
            )
        cells["n"][c] = n
    return cells


def check_against_reference(state, rb, win, window, now, n_max=None, decay=None):
    """Every sampled window agrees with the reference walk from its (lane, start slot).

    Returns the set of (lane, slot) cells the sample hit."""
    cells = reference_cells(rb, window, now, n_max, decay)
    lane, start = np.asarray(win.lane), np.asarray(win.start)
    c = (lane, start)
    assert cells["written"][c].all(), "sampled an unwritten slot"
    reward = np.asarray(win.reward)
    assert not np.any(reward[:, 0] == SENTINEL)
    np.testing.assert_array_equal(
        np.asarray(win.slot), (start[:, None] + np.arange(window)) % rb.capacity
    )
    k = cells["max_n"][c]
    valid = np.arange(window)[None, :] < k[:, None]
    np.testing.assert_array_equal(np.asarray(win.valid), valid)
    np.testing.assert_array_equal(np.asarray(win.max_n), k)
    np.testing.assert_array_equal(np.asarray(win.policy_age), cells["age"][c])
    for name in ("reward", "terminated", "truncated"):
        got = np.asarray(getattr(win, name))
        np.testing.assert_array_equal(np.where(valid, got, 0), np.where(valid, cells[name][c], 0))
    assert not np.any(reward[valid] == SENTINEL)
    obs = np.asarray(buffer.gather_window(state, win, "obs"))
    np.testing.assert_array_equal(obs[valid], cells["obs"][c][valid])
    np.testing.assert_array_equal(
        np.asarray(buffer.gather(state, win, "action")), cells["action0"][c]
    )
    # The effective n (off by one only next to a .5 rounding boundary) and what it bootstraps from.
    n = np.asarray(win.n)
    off = n != cells["n"][c]
    assert np.all(~off | ((np.abs(n - cells["n"][c]) == 1) & cells["n_near_half"][c]))
    # s_{t+n}: the reference's next_obs of step n - 1 (the final obs where the episode was cut).
    boot = np.asarray(buffer.gather_bootstrap(state, win, "next_obs"))
    np.testing.assert_array_equal(boot, cells["next_obs"][c][np.arange(len(n)), n - 1])
    # The masked-discount target (gamma^k, the terminal flag read at n - 1 only) is Eq. 1 by the
    # loop reference on the reference's window, and equals the general cumprod kernel.
    gamma = 0.9
    v = np.linspace(-5.0, 5.0, len(n)).astype(np.float32)
    got = np.asarray(buffer.nstep_target(state, win, gamma, jnp.asarray(v)))
    want = [ref.nstep_return(cells["reward"][c][b], gamma * (1.0 - cells["terminated"][c][b]),
                             int(n[b]), v[b]) for b in range(len(n))]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    general = targets.nstep_return(win.reward, buffer.discounts(win, gamma), win.n, jnp.asarray(v))
    np.testing.assert_allclose(got, np.asarray(general), rtol=1e-5, atol=1e-5)
    return set(zip(lane.tolist(), start.tolist(), strict=True))


@st.composite
def buffers(draw):
    num_lanes = draw(st.integers(1, 4))
    capacity = draw(st.integers(1, 12))
    num_adds = draw(st.integers(1, 40))
    p_term = draw(st.sampled_from([0.0, 0.1, 0.3]))
    p_trunc = draw(st.sampled_from([0.0, 0.1, 0.3]))
    seed = draw(st.integers(0, 2**32 - 1))
    return num_lanes, capacity, num_adds, p_term, p_trunc, seed


@SETTINGS
@given(
    cfg=buffers(),
    window=st.sampled_from([3, 16]),
    n_max=st.one_of(st.none(), st.integers(1, 16)),
    decay=st.sampled_from([math.inf, 3.0, 40.0]),
    extra_age=st.integers(0, 20),
)
def test_sample_matches_reference(cfg, window, n_max, decay, extra_age):
    num_lanes, capacity, num_adds, p_term, p_trunc, seed = cfg
    steps, counters = make_stream(seed, num_lanes, num_adds, p_term, p_trunc)
    state, rb = fill(num_lanes, capacity, steps, counters)
    assert int(state.size) == rb.size and int(state.pos) == rb.pos
    now = int(counters[-1]) + extra_age
    # Eager: jitting sample would compile it afresh for every buffer shape (~1.5 s each on CPU).
    win = buffer.sample(
        state,
        jax.random.PRNGKey(seed % 2**31),
        1024,
        window,
        now,
        n_max=n_max,
        decay=None if n_max is None else decay,
    )
    seen = check_against_reference(state, rb, win, window, now, n_max, decay)
    # 1024 uniform draws over at most 48 cells: every written (lane, slot) is hit
    # (miss probability below 1e-7 for any one example).
    assert set(seen) == set(rb.written())


@SETTINGS
@given(
    cfg=buffers(),
    window=st.sampled_from([3, 16]),
    n_max=st.integers(1, 16),
    decay=st.sampled_from([math.inf, 3.0, 40.0]),
    extra_age=st.integers(0, 20),
)
def test_n_distribution_matches_reference(cfg, window, n_max, decay, extra_age):
    """The metrics' distribution of effective n (percentiles, fraction cut by an episode end or
    the write head) agree with the reference walk over the very windows the probe draws."""
    num_lanes, capacity, num_adds, p_term, p_trunc, seed = cfg
    state, rb = fill(num_lanes, capacity, *make_stream(seed, num_lanes, num_adds, p_term, p_trunc))
    now = int(make_stream(seed, num_lanes, num_adds, p_term, p_trunc)[1][-1]) + extra_age
    key = jax.random.PRNGKey(seed % 2**31)
    variant = TargetParams(n_max=jnp.int32(n_max), decay=jnp.float32(decay))
    # 257 samples: the 'nearest' percentile index q * 256 / 100 (25.6, 128, 230.4) is never a tie,
    # which jnp and numpy break differently (with 256 every one was: 25.5, 127.5, 229.5).
    got = n_distribution(state, key, window, now, variant, num_samples=257)
    win = buffer.sample(state, key, 257, window, now, n_max=n_max, decay=decay)
    cells = reference_cells(rb, window, now, n_max, decay)
    c = (np.asarray(win.lane), np.asarray(win.start))
    tie = cells["n_near_half"][c]  # float32 and Python may round a k + 0.5 differently
    n_ref = np.where(tie, np.asarray(win.n), cells["n"][c])
    chosen = np.array([ref.adaptive_n(a, n_max, decay) for a in cells["age"][c]])
    chosen = np.where(tie, np.asarray(targets.adaptive_n(win.policy_age, n_max, decay)), chosen)
    for q in (10, 50, 90):
        assert float(got[f"n_effective_p{q}"]) == np.percentile(n_ref, q, method="nearest")
    assert float(got["n_clipped_frac"]) == pytest.approx(np.mean(n_ref < chosen))
    assert 1 <= float(got["n_effective_p10"]) <= float(got["n_effective_p90"]) <= min(n_max, window)


def test_n_distribution_of_an_empty_buffer_is_nan():
    variant = TargetParams(n_max=jnp.int32(4), decay=jnp.float32(math.inf))
    got = n_distribution(empty(2, 4), jax.random.PRNGKey(0), 3, 0, variant)
    assert set(got) == set(N_DISTRIBUTION_COLUMNS)
    assert all(np.isnan(float(v)) for v in got.values())


def test_empty_slots_never_sampled():
    state, rb = fill(3, 10, *make_stream(0, 3, 4, 0.0, 0.0))
    win = buffer.sample(state, jax.random.PRNGKey(0), 1024, 6, 10)
    assert set(np.asarray(win.start).tolist()) == {0, 1, 2, 3}
    assert not np.any(np.asarray(win.reward)[np.asarray(win.valid)] == SENTINEL)
    # Invalid steps past the write head may hold the sentinel; valid ones never do.
    assert np.any(np.asarray(win.reward) == SENTINEL)


def test_empty_buffer_windows_are_all_invalid():
    """Before the first add nothing is valid (max_n = 0), so a masked loss ignores every sample."""
    win = buffer.sample(empty(2, 4), jax.random.PRNGKey(0), 1024, 3, 0)
    assert not np.asarray(win.valid).any()
    np.testing.assert_array_equal(win.max_n, 0)


def by_start(win, lane, slot):
    sel = (np.asarray(win.lane) == lane) & (np.asarray(win.start) == slot)
    assert sel.any(), "the sample never drew this start slot"
    return np.flatnonzero(sel)


def test_write_head_and_wrap_around():
    capacity = 4
    steps, counters = make_stream(0, 1, 10, 0.0, 0.0)  # 10 adds: wraps twice, head at slot 2
    state, rb = fill(1, capacity, steps, counters)
    assert int(state.pos) == 2 and int(state.size) == 4
    win = buffer.sample(state, jax.random.PRNGKey(1), 1024, 6, int(counters[-1]))
    # The newest transition (slot 1, step 9) is at the write head: nothing after it.
    for b in by_start(win, 0, 1):
        assert int(win.max_n[b]) == 1 and float(win.reward[b, 0]) == 90.0
    # The oldest live one (slot 2, step 6) runs over the wrap to the head: steps 6, 7, 8, 9.
    for b in by_start(win, 0, 2):
        np.testing.assert_array_equal(win.slot[b], [2, 3, 0, 1, 2, 3])
        assert int(win.max_n[b]) == 4
        np.testing.assert_array_equal(win.reward[b, :4], [60.0, 70.0, 80.0, 90.0])
    # Before the buffer is full the head is ahead of the data: slot 3 of 5 adds, capacity 8.
    state, _ = fill(1, 8, *make_stream(0, 1, 5, 0.0, 0.0))
    win = buffer.sample(state, jax.random.PRNGKey(2), 1024, 8, 0)
    for slot in range(5):
        for b in by_start(win, 0, slot):
            assert int(win.max_n[b]) == 5 - slot
    # Capacity 1: every window is one step.
    state, _ = fill(2, 1, *make_stream(0, 2, 3, 0.0, 0.0))
    win = buffer.sample(state, jax.random.PRNGKey(3), 1024, 4, 0)
    np.testing.assert_array_equal(win.max_n, 1)
    np.testing.assert_array_equal(win.reward[:, 0], 20.0 + np.asarray(win.lane))


def stream_with_flags(num_adds, flags):
    steps, counters = make_stream(0, 1, num_adds, 0.0, 0.0)
    for i, flag in flags.items():
        steps[i][flag] = np.array([True])
    return steps, np.zeros(num_adds, np.int64)


def test_truncated_step_ends_window_and_bootstraps_from_final_obs():
    steps, counters = stream_with_flags(8, {2: "truncated"})
    state, _ = fill(1, 8, steps, counters)
    win = buffer.sample(state, jax.random.PRNGKey(0), 1024, 6, 0, n_max=6, decay=math.inf)
    gamma = 0.9
    for b in by_start(win, 0, 0):
        assert int(win.max_n[b]) == 3 and int(win.n[b]) == 3
        np.testing.assert_array_equal(win.valid[b], [1, 1, 1, 0, 0, 0])
    boot = np.asarray(buffer.gather_bootstrap(state, win, "next_obs"))
    b = by_start(win, 0, 0)[0]
    np.testing.assert_array_equal(boot[b], [2.5, 0.0])  # final obs of the episode (step 2)
    assert boot[b, 0] != 3.0  # not the next episode's first obs
    # Truncation is not termination: the target still bootstraps, with gamma^3.
    d = buffer.discounts(win, gamma)
    np.testing.assert_allclose(d[b, :3], gamma)
    value = jnp.full(win.n.shape, 100.0)
    g = targets.nstep_return(win.reward, d, win.n, value)
    np.testing.assert_allclose(g[b], 0 + gamma * 10 + gamma**2 * 20 + gamma**3 * 100, rtol=1e-6)
    # The next episode starts at slot 3 and runs to the head.
    for b in by_start(win, 0, 3):
        assert int(win.max_n[b]) == 5


def test_terminated_step_has_zero_discount():
    steps, counters = stream_with_flags(8, {1: "terminated"})
    state, _ = fill(1, 8, steps, counters)
    win = buffer.sample(state, jax.random.PRNGKey(0), 1024, 5, 0, n_max=5, decay=math.inf)
    b = by_start(win, 0, 0)[0]
    assert int(win.max_n[b]) == 2 and int(win.n[b]) == 2
    d = np.asarray(buffer.discounts(win, 0.9))
    np.testing.assert_allclose(d[b, :2], [0.9, 0.0])
    g = targets.nstep_return(win.reward, jnp.asarray(d), win.n, jnp.full(win.n.shape, 1e6))
    np.testing.assert_allclose(g[b], 0.0 + 0.9 * 10.0)  # no bootstrap past a terminal
    # A window starting at the terminal step itself has n = 1 and discount 0.
    b = by_start(win, 0, 1)[0]
    assert int(win.n[b]) == 1
    np.testing.assert_allclose(g[b], 10.0)


def test_n_equals_one_and_n_max():
    steps, counters = make_stream(0, 2, 12, 0.0, 0.0)
    state, rb = fill(2, 16, steps, counters)
    now = int(counters[-1])
    key = jax.random.PRNGKey(0)
    # n_max = 1: one-step targets, bootstrapping from each transition's own next_obs.
    win = buffer.sample(state, key, 1024, 8, now, n_max=1, decay=100.0)
    np.testing.assert_array_equal(win.n, 1)
    boot = buffer.gather_bootstrap(state, win, "next_obs")
    np.testing.assert_array_equal(boot, buffer.gather(state, win, "next_obs", 0))
    # decay = inf: n = n_max wherever the window has that many steps.
    win = buffer.sample(state, key, 1024, 8, now + 10**6, n_max=8, decay=math.inf)
    np.testing.assert_array_equal(win.n, np.minimum(8, np.asarray(win.max_n)))
    assert np.any(np.asarray(win.n) == 8)
    check_against_reference(state, rb, win, 8, now + 10**6, 8, math.inf)
    # Age >= decay: n = 1 whatever n_max.
    win = buffer.sample(state, key, 1024, 8, now + 1000, n_max=8, decay=10.0)
    np.testing.assert_array_equal(win.n, 1)


def test_changing_n_max_decay_and_counter_never_recompiles():
    state, _ = fill(2, 16, *make_stream(0, 2, 12, 0.1, 0.1))

    def call(now, n_max, decay):
        return buffer.sample(state, jax.random.PRNGKey(now), 64, 8, now, n_max, decay)

    g = jax.jit(call)
    for now, n_max, decay in ((0, 1, 10.0), (5, 8, math.inf), (9, 4, 1e5)):
        g(jnp.int32(now), jnp.int32(n_max), jnp.float32(decay))
    assert g._cache_size() == 1


# --------------------------------------------------------------------------------------------
# Transformations: jit, vmap over seeds, scan.
# --------------------------------------------------------------------------------------------


def stacked(steps):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *steps)


def test_eager_jit_and_scan_agree():
    steps, counters = make_stream(3, 3, 17, 0.2, 0.2)
    eager, _ = fill(3, 5, steps, counters, jit=False)
    jitted, _ = fill(3, 5, steps, counters, jit=True)

    def body(state, x):
        tr, count = x
        return buffer.add(state, tr, count), None

    scanned, _ = jax.jit(lambda s, xs: jax.lax.scan(body, s, xs))(
        empty(3, 5), (stacked(steps), jnp.asarray(counters, jnp.int32))
    )
    for other in (jitted, scanned):
        jax.tree.map(np.testing.assert_array_equal, eager, other)
    key = jax.random.PRNGKey(7)
    w_eager = buffer.sample(eager, key, 1024, 4, 50, n_max=4, decay=20.0)
    w_jit = sample_jit(scanned, key, 1024, 4, 50, n_max=4, decay=20.0)
    jax.tree.map(np.testing.assert_array_equal, w_eager, w_jit)


def test_vmap_over_seeds():
    num_seeds, num_lanes, capacity, window = 3, 2, 6, 4
    streams = [make_stream(s, num_lanes, 9, 0.2, 0.2) for s in range(num_seeds)]
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)

    @jax.jit
    def run(keys, xs, counts):
        states = jax.vmap(lambda _: empty(num_lanes, capacity))(keys)

        def body(states, x):
            tr, count = x
            return jax.vmap(buffer.add)(states, tr, count), None

        # Scan over time, vmap over seeds: xs are [time, seed, lane, ...].
        states, _ = jax.lax.scan(body, states, (xs, counts))
        sample = lambda s, k: buffer.sample(s, k, 1024, window, 30, n_max=4, decay=10.0)
        return states, jax.vmap(sample)(states, keys)

    xs = jax.tree.map(lambda *a: jnp.stack(a, axis=1), *[stacked(s) for s, _ in streams])
    counts = jnp.stack([jnp.asarray(c, jnp.int32) for _, c in streams], axis=1)
    states, wins = run(keys, xs, counts)
    assert states.insert_step.shape == (num_seeds, num_lanes, capacity)
    for s, (steps, counters) in enumerate(streams):
        one_state, rb = fill(num_lanes, capacity, steps, counters)
        jax.tree.map(
            np.testing.assert_array_equal, one_state, jax.tree.map(lambda x, s=s: x[s], states)
        )
        win = jax.tree.map(lambda x, s=s: x[s], wins)
        check_against_reference(one_state, rb, win, window, 30, 4, 10.0)
        single = buffer.sample(one_state, keys[s], 1024, window, 30, n_max=4, decay=10.0)
        jax.tree.map(np.testing.assert_array_equal, single, win)


def test_add_is_an_in_place_update():
    """add lowers to dynamic-update-slice, aliases its buffers under donation, copies nothing
    of capacity size (so its cost is flat in capacity)."""
    capacity = 4099  # a size no other dimension has
    state = buffer.init(example(), 2, capacity)
    tr = jax.tree.map(lambda x: jnp.zeros((2,) + x.shape, x.dtype), example())
    jaxpr = str(jax.make_jaxpr(buffer.add)(state, tr, 0))
    assert "dynamic_update_slice" in jaxpr
    assert "scatter" not in jaxpr and "concatenate" not in jaxpr
    hlo = jax.jit(buffer.add, donate_argnums=0).lower(state, tr, 0).compile().as_text()
    assert "input_output_alias" in hlo
    big_copies = [
        line
        for line in hlo.splitlines()
        if re.search(rf"\[[^\]]*{capacity}[^\]]*\][^=]* copy\(", line)
    ]
    assert not big_copies, big_copies



def test_every_read_index_is_materialised_before_its_gather():
    """Each read of the storage (sample's window fields, gather, gather_window) takes its index
    through an optimization barrier, so XLA cannot fuse the index computation (random draws
    included) into the gather's consumer and recompute it per element read: on the GPU that cost
    the MinAtar program 440 of its 780 us per iteration (benchmarks/RESULTS.md, session 10)."""
    state = buffer.add(buffer.init(example(), 2, 16), jax.tree.map(
        lambda x: jnp.ones((2,) + x.shape, x.dtype), example()), 0)

    def reads(key):
        win = buffer.sample(state, key, 8, 4, 1, n_max=4, decay=2.0)
        return buffer.gather_bootstrap(state, win), buffer.gather_window(state, win, "obs"), win.reward

    jaxpr = str(jax.make_jaxpr(reads)(jax.random.PRNGKey(0)))
    assert jaxpr.count("optimization_barrier") >= jaxpr.count(" gather[") > 0
def test_add_without_advance_is_a_no_op_even_when_full():
    """``advance=False`` (traced) changes nothing: not the head slot's data or stamp (which, in a
    full buffer, is the oldest live transition), not pos or size; ``advance=True`` traced is the
    ordinary add. Checked at a partly filled buffer and at a full, wrapped one."""
    tr = jax.tree.map(lambda x: jnp.full((1,) + x.shape, 7, x.dtype), example())
    add = jax.jit(buffer.add)
    for n_adds in (3, 10):  # capacity 4: partly filled, then full with the head at slot 2
        state, _ = fill(1, 4, *make_stream(0, 1, n_adds, 0.0, 0.0))
        same = add(state, tr, 99, jnp.bool_(False))
        for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(state), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        moved = add(state, tr, 99, jnp.bool_(True))
        want = buffer.add(state, tr, 99)
        for a, b in zip(jax.tree.leaves(moved), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert int(moved.size) == min(n_adds + 1, 4)


# --------------------------------------------------------------------------------------------
# Uniformity and misuse.
# --------------------------------------------------------------------------------------------


def test_start_slots_uniform_over_full_buffer():
    num_lanes, capacity = 3, 8
    state, _ = fill(num_lanes, capacity, *make_stream(0, num_lanes, 21, 0.1, 0.1))  # full, wrapped
    cells = []
    for key in jax.random.split(jax.random.PRNGKey(42), 40):  # 40 x 1024 draws, one shape
        win = buffer.sample(state, key, 1024, 1, 0)
        cells.append(np.asarray(win.lane) * capacity + np.asarray(win.start))
    cells = np.concatenate(cells)
    counts = np.bincount(cells, minlength=num_lanes * capacity)
    expected = len(cells) / (num_lanes * capacity)
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    # 23 degrees of freedom: mean 23, sd 6.8; 80 is beyond 8 sd (p < 1e-7).
    assert chi2 < 80.0, (chi2, counts)
    # Each cell within 6 sd of its expectation (sd = sqrt(1707) = 41, 6 sd is 15%).
    assert np.all(np.abs(counts / expected - 1.0) < 0.15), counts


def test_misuse_raises():
    with pytest.raises(ValueError, match="required fields"):
        buffer.init({"reward": jnp.float32(0)}, 1, 4)
    with pytest.raises(ValueError):
        buffer.init(example(), 0, 4)
    with pytest.raises(ValueError):
        buffer.init(example(), 2, 0)
    state = buffer.init(example(), 2, 4)
    with pytest.raises(ValueError, match="window"):
        buffer.sample(state, jax.random.PRNGKey(0), 4, 0, 0)
    bad = jax.tree.map(lambda x: jnp.zeros((3,) + x.shape, x.dtype), example())  # 3 lanes, not 2
    with pytest.raises(AssertionError):
        buffer.add(state, bad, 0)
    missing = {
        k: v
        for k, v in jax.tree.map(lambda x: jnp.zeros((2,) + x.shape, x.dtype), example()).items()
        if k != "obs"
    }
    with pytest.raises((AssertionError, ValueError)):
        buffer.add(state, missing, 0)


# --------------------------------------------------------------------------------------------
# Compact replay: next_obs derived from the next slot, a final-observation ring and the head.
# --------------------------------------------------------------------------------------------


def time_limit_stream(seed, num_lanes, num_adds, time_limit, p_term):
    """Transitions of env lanes with a time limit: obs (step, lane, episode), next_obs the next
    step's obs within an episode and a distinct final observation where an episode ends (at a
    termination, or a truncation after exactly ``time_limit`` steps, the densest truncations a
    time limit allows)."""
    rng = np.random.default_rng(seed)
    t_in_episode = np.zeros(num_lanes, int)
    episode = np.zeros(num_lanes, int)
    obs = np.stack([np.zeros(num_lanes), np.arange(num_lanes), episode], -1).astype(np.float32)
    steps, counters = [], np.cumsum(rng.choice([0, 1, 3], size=num_adds)).astype(np.int64)
    for i in range(num_adds):
        t_in_episode += 1
        terminated = rng.random(num_lanes) < p_term
        truncated = (t_in_episode >= time_limit) & ~terminated
        ended = terminated | truncated
        following = np.stack([np.full(num_lanes, i + 1), np.arange(num_lanes), episode], -1)
        final = following + np.array([0.5, 0.0, 0.0])  # the episode's own last observation
        next_obs = np.where(ended[:, None], final, following).astype(np.float32)
        steps.append({
            "reward": (10.0 * i + np.arange(num_lanes)).astype(np.float32),
            "terminated": terminated, "truncated": truncated,
            "obs": obs, "next_obs": next_obs,
            "action": (100 * i + np.arange(num_lanes)).astype(np.int32),
            "log_mu": rng.normal(size=num_lanes).astype(np.float32),
        })
        episode = episode + ended
        t_in_episode = np.where(ended, 0, t_in_episode)
        obs = np.where(ended[:, None], np.stack(
            [np.full(num_lanes, i + 1), np.arange(num_lanes), episode], -1), following
        ).astype(np.float32)
    return steps, counters


def compact_example():
    ex = example()
    return dict(ex, obs=jnp.zeros((3,), jnp.float32), next_obs=jnp.zeros((3,), jnp.float32))


@settings(SETTINGS, max_examples=12)  # each example compiles its own shapes (CI time)
@given(
    num_lanes=st.integers(1, 3),
    capacity=st.integers(1, 12),
    time_limit=st.integers(1, 5),
    num_adds=st.integers(1, 40),
    p_term=st.sampled_from([0.0, 0.1, 0.4]),
    window=st.integers(1, 6),
    seed=st.integers(0, 2**16),
)
def test_compact_next_obs_matches_stored(num_lanes, capacity, time_limit, num_adds, p_term,
                                         window, seed):
    """A compact buffer's next_obs equals the stored layout's at every valid non-terminal window
    step (gather at each k, gather_window, gather_bootstrap), through wrap-around and at the
    write head, with truncations as dense as the time limit allows; at terminal steps it is
    finite. Every other field and the window itself are identical."""
    steps, counters = time_limit_stream(seed, num_lanes, num_adds, time_limit, p_term)
    stored = buffer.init(compact_example(), num_lanes, capacity)
    compact = buffer.init(compact_example(), num_lanes, capacity, compact_next_obs=True,
                          time_limit=time_limit)
    assert "next_obs" not in compact.data
    for tr, count in zip(steps, counters, strict=True):
        stored = add_jit(stored, tr, int(count))
        compact = add_jit(compact, tr, int(count))
    now = int(counters[-1]) + 2
    key = jax.random.PRNGKey(seed)
    win_s = sample_jit(stored, key, 256, window, now, n_max=window, decay=5.0)
    win_c = sample_jit(compact, key, 256, window, now, n_max=window, decay=5.0)
    jax.tree.map(np.testing.assert_array_equal, win_s, win_c)
    valid = np.asarray(win_s.valid)
    terminal = np.asarray(win_s.terminated) > 0
    check = valid & ~terminal
    full_s = np.asarray(buffer.gather_window(stored, win_s, "next_obs"))
    full_c = np.asarray(buffer.gather_window(compact, win_c, "next_obs"))
    np.testing.assert_array_equal(full_c[check], full_s[check])
    assert np.all(np.isfinite(full_c[valid]))
    for k in range(window):
        at_k = np.asarray(buffer.gather(compact, win_c, "next_obs", k))
        np.testing.assert_array_equal(at_k[check[:, k]], full_s[check[:, k], k])
    boot_s = np.asarray(buffer.gather_bootstrap(stored, win_s))
    boot_c = np.asarray(buffer.gather_bootstrap(compact, win_c))
    n = np.asarray(win_s.n)
    last_terminal = terminal[np.arange(len(n)), n - 1]
    np.testing.assert_array_equal(boot_c[~last_terminal], boot_s[~last_terminal])
    for name in ("obs", "action", "reward", "log_mu"):
        np.testing.assert_array_equal(np.asarray(buffer.gather_window(compact, win_c, name)),
                                      np.asarray(buffer.gather_window(stored, win_s, name)))


def test_compact_buffer_halves_observation_storage_and_is_in_place():
    """The compact layout drops the [lanes, capacity, obs] next_obs array for a ring of
    ceil(capacity / L) entries per lane; its add still copies nothing of capacity size under
    donation, and a traced advance=False leaves every field as it was."""
    capacity = 4099
    ex = compact_example()
    stored = buffer.init(ex, 2, capacity)
    compact = buffer.init(ex, 2, capacity, compact_next_obs=True, time_limit=1000)
    assert compact.final_obs.shape == (2, buffer.ring_entries(capacity, 1000), 3) == (2, 5, 3)
    assert compact.final_slot.shape == (2, 5)
    nbytes = lambda s: sum(x.nbytes for x in jax.tree.leaves(s))  # noqa: E731
    saved = nbytes(stored) - nbytes(compact)
    # next_obs [2, 4099, 3] float32 out; a ring [2, 5, 3] with its owner slots [2, 5], the head
    # [2, 3], the counters [2] and one int32 per slot in.
    assert saved == 4 * (2 * capacity * 3 - 2 * 5 * 3 - 2 * 5 - 2 * 3 - 2 - 2 * capacity)
    tr = jax.tree.map(lambda x: jnp.ones((2,) + x.shape, x.dtype), ex)
    hlo = jax.jit(buffer.add, donate_argnums=0).lower(compact, tr, 0).compile().as_text()
    assert "input_output_alias" in hlo
    big_copies = [line for line in hlo.splitlines()
                  if re.search(rf"\[[^\]]*{capacity}[^\]]*\][^=]* copy\(", line)]
    assert not big_copies, big_copies
    tr = dict(tr, truncated=jnp.ones((2,), bool))
    after = buffer.add(compact, tr, 3)
    same = jax.jit(buffer.add)(after, jax.tree.map(lambda x: x * 0, tr), 9, jnp.bool_(False))
    for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(after), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(after.final_count).tolist() == [1, 1]


def test_compact_buffer_misuse_raises():
    with pytest.raises(ValueError, match="time_limit"):
        buffer.init(compact_example(), 1, 4, compact_next_obs=True)
    with pytest.raises(ValueError, match="obs and next_obs"):
        buffer.init({k: v for k, v in compact_example().items() if k != "next_obs"}, 1, 4,
                    compact_next_obs=True, time_limit=3)
    bad = dict(compact_example(), next_obs=jnp.zeros((2,), jnp.float32))
    with pytest.raises(ValueError, match="alike"):
        buffer.init(bad, 1, 4, compact_next_obs=True, time_limit=3)
    state = buffer.init(compact_example(), 1, 4, compact_next_obs=True, time_limit=3)
    tr = {k: v[None] for k, v in compact_example().items() if k != "next_obs"}
    with pytest.raises(ValueError, match="next_obs"):
        buffer.add(state, tr, 0)


@jax.jit
def _read_every_slot(compact):
    lanes, capacity = compact.num_lanes, compact.capacity
    lane, slot = jnp.meshgrid(jnp.arange(lanes), jnp.arange(capacity), indexing="ij")
    return buffer._read(compact, "next_obs", lane, slot)


def _live_next_obs(stored, compact):
    """Every written (lane, slot) of both layouts: (stored next_obs, compact read, terminal)."""
    size = int(stored.size)
    got = np.asarray(_read_every_slot(compact))[:, :size].reshape(-1, 3)
    want = np.asarray(stored.data["next_obs"])[:, :size].reshape(-1, 3)
    terminal = np.asarray(stored.data["terminated"])[:, :size].astype(bool).reshape(-1)
    return want, got, terminal


@SETTINGS
@given(
    num_lanes=st.integers(1, 2),
    capacity=st.integers(1, 11),
    time_limit=st.integers(1, 6),
    num_adds=st.integers(1, 36),
    p_term=st.sampled_from([0.0, 0.0, 0.15, 0.5]),
    p_noop=st.sampled_from([0.0, 0.3]),
    seed=st.integers(0, 2**16),
)
def test_compact_next_obs_of_every_live_slot_after_every_add(num_lanes, capacity, time_limit,
                                                             num_adds, p_term, p_noop, seed):
    """After every add -- among them traced advance=False no-ops carrying a truncation and
    garbage -- every written slot's derived next_obs equals the stored one (terminal slots:
    finite), with truncations as dense as the time limit allows and capacities that L does and
    does not divide."""
    steps, counters = time_limit_stream(seed, num_lanes, num_adds, time_limit, p_term)
    rng = np.random.default_rng(seed + 1)
    stored = buffer.init(compact_example(), num_lanes, capacity)
    compact = buffer.init(compact_example(), num_lanes, capacity, compact_next_obs=True,
                          time_limit=time_limit)
    garbage = jax.tree.map(lambda x: x + 77, steps[0])
    garbage = dict(garbage, truncated=np.ones(num_lanes, bool), terminated=np.zeros(num_lanes, bool))
    for tr, count in zip(steps, counters, strict=True):
        if rng.random() < p_noop:
            stored = add_jit(stored, garbage, 0, jnp.bool_(False))
            compact = add_jit(compact, garbage, 0, jnp.bool_(False))
        stored = add_jit(stored, tr, int(count))
        compact = add_jit(compact, tr, int(count))
        want, got, terminal = _live_next_obs(stored, compact)
        np.testing.assert_array_equal(got[~terminal], want[~terminal])
        assert np.all(np.isfinite(got))


def test_a_ring_one_entry_short_is_caught():
    """The ring size is tight: with one entry fewer than ring_entries, capacity 5 and truncations
    every 2 steps, a live truncated slot's entry is reused; the read is NaN (the owner check),
    never another episode's final observation."""
    steps, counters = time_limit_stream(0, 1, 20, 2, 0.0)
    short = buffer.init(compact_example(), 1, 5, compact_next_obs=True, time_limit=2)
    assert buffer.ring_entries(5, 2) == 3
    trimmed = lambda x: x[:, :2]  # noqa: E731
    short = short.replace(final_obs=trimmed(short.final_obs), final_slot=trimmed(short.final_slot))
    stored = buffer.init(compact_example(), 1, 5)
    stale = 0
    for tr, count in zip(steps, counters, strict=True):
        stored, short = buffer.add(stored, tr, int(count)), buffer.add(short, tr, int(count))
        want, got, terminal = _live_next_obs(stored, short)
        ok = np.all(got == want, axis=-1)
        assert np.all(ok | np.all(np.isnan(got), axis=-1))  # right, or NaN: never a wrong value
        stale += int(np.sum(~ok))
    assert stale > 0


def test_decay_without_n_max_is_an_error_not_ignored():
    steps, counters = stream_with_flags(8, {})
    state, _ = fill(1, 8, steps, counters)
    with pytest.raises(ValueError, match="decay was given without n_max"):
        buffer.sample(state, jax.random.PRNGKey(0), 16, 4, 0, decay=10.0)
    with pytest.raises(ValueError, match="window must be >= 1"):
        buffer.sample(state, jax.random.PRNGKey(0), 16, 0, 0)
