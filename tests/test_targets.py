"""Property tests of anstep_jax.targets against the loop references and against rlax."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anstep_jax import targets

try:
    import rlax
except ImportError:  # pragma: no cover - rlax is a dev extra
    rlax = None

requires_rlax = pytest.mark.skipif(rlax is None, reason="rlax is not installed")

try:  # tests/ as a package, or tests/ on sys.path (pytest's default rootdir-less import)
    from tests import reference as ref
except ImportError:  # pragma: no cover
    import reference as ref

SETTINGS = settings(max_examples=40, deadline=None, print_blob=True)
seeds = st.integers(0, 2**32 - 1)
# Shapes come from small sets so that the jitted kernels compile once per shape, not per example
# (B = 1 and T = 1 are the edge cases; T = 16 exercises a longer window).
batches = st.sampled_from([1, 3, 8])
windows = st.sampled_from([1, 2, 3, 7, 16])
rlax_batches = st.sampled_from([1, 8])  # rlax compiles slower: fewer shapes
rlax_windows = st.sampled_from([1, 4, 16])
nstep = jax.jit(targets.nstep_return)
retrace = jax.jit(targets.retrace_return)
adaptive = jax.jit(targets.adaptive_n)


def make_window(seed: int, batch: int, window: int, terminal_prob: float, gamma: float = 0.97):
    """Random rewards / discounts (with terminal zeros) / n in [1, T] / bootstrap values."""
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(batch, window)).astype(np.float32)
    terminated = rng.random((batch, window)) < terminal_prob
    discounts = (gamma * (1.0 - terminated)).astype(np.float32)
    n = rng.integers(1, window + 1, size=(batch,)).astype(np.int32)
    bootstrap = (3.0 * rng.normal(size=(batch,))).astype(np.float32)
    return rewards, discounts, n, bootstrap


def ref_nstep(rewards, discounts, n, bootstrap):
    return np.array(
        [ref.nstep_return(rewards[b], discounts[b], int(n[b]), bootstrap[b]) for b in range(len(n))]
    )


def assert_n_close(got, ages, n_max, decay):
    """Exact agreement with the float64 reference, off by one only next to a .5 boundary."""
    got = np.asarray(got)
    for g, age in zip(got.ravel(), np.asarray(ages).ravel(), strict=True):
        want = ref.adaptive_n(age, n_max, decay)
        if g != want:
            raw = ref.adaptive_n_float(age, n_max, decay)
            assert abs(int(g) - want) == 1 and ref.near_half(raw), (age, n_max, decay, g, want, raw)


# --------------------------------------------------------------------------------------------
# adaptive_n
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(
    ages=st.lists(st.integers(0, 5000), min_size=16, max_size=16),
    n_max=st.integers(1, 512),
    decay=st.one_of(st.floats(0.5, 4000.0), st.just(math.inf)),
)
def test_adaptive_n_matches_reference(ages, n_max, decay):
    got = adaptive(jnp.asarray(ages, jnp.int32), n_max, decay)
    assert got.dtype == jnp.int32 and got.shape == (len(ages),)
    assert np.all((np.asarray(got) >= 1) & (np.asarray(got) <= n_max))
    assert_n_close(got, ages, n_max, decay)


@SETTINGS
@given(ages=st.lists(st.floats(0.0, 3000.0), min_size=16, max_size=16), n_max=st.integers(1, 256))
def test_adaptive_n_float_ages(ages, n_max):
    decay = 1000.0
    got = adaptive(jnp.asarray(ages, jnp.float32), n_max, decay)
    # float32 ages: compare with the reference at the float32 value actually used.
    assert_n_close(got, np.asarray(ages, np.float32).astype(np.float64), n_max, decay)


def test_adaptive_n_named_cases():
    ages = jnp.array([0, 1, 10, 99, 100, 101, 10**6, 2**30], jnp.int32)
    # decay = inf: a fixed n of n_max for every age.
    np.testing.assert_array_equal(targets.adaptive_n(ages, 32, math.inf), 32)
    # age 0 gives n_max; age >= decay gives 1.
    for n_max in (1, 2, 7, 8, 32, 128, 512):
        assert int(targets.adaptive_n(0, n_max, 100.0)) == n_max
        np.testing.assert_array_equal(targets.adaptive_n(ages[4:], n_max, 100.0), 1)
    # Negative ages are treated as fresh data.
    assert int(targets.adaptive_n(-5, 16, 100.0)) == 16
    # n_max = 1 is always 1.
    np.testing.assert_array_equal(targets.adaptive_n(ages, 1, 50.0), 1)
    # The halfway age: n_max * exp(-ln(n_max) / 2) = sqrt(n_max).
    assert int(targets.adaptive_n(50, 64, 100.0)) == 8


@pytest.mark.parametrize("n_max,decay", [(512, 1000.0), (128, 37.5), (8, 1e5), (3, 10.0)])
def test_adaptive_n_monotone_in_age(n_max, decay):
    ages = jnp.arange(0, int(1.5 * min(decay, 5000)) + 2, dtype=jnp.int32)
    n = np.asarray(targets.adaptive_n(ages, n_max, decay))
    assert n[0] == n_max and np.all(np.diff(n) <= 0)
    assert (n[-1] == 1) == (float(ages[-1]) >= decay)


def test_adaptive_n_broadcasts_per_sample_parameters():
    ages = jnp.array([0, 50, 100, 0])
    n_max = jnp.array([16, 16, 16, 4])
    decay = jnp.array([100.0, 100.0, 100.0, jnp.inf])
    np.testing.assert_array_equal(targets.adaptive_n(ages, n_max, decay), [16, 4, 1, 4])


# --------------------------------------------------------------------------------------------
# nstep_return
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(
    seed=seeds,
    batch=batches,
    window=windows,
    terminal_prob=st.sampled_from([0.0, 0.1, 0.3, 1.0]),
)
def test_nstep_return_matches_reference(seed, batch, window, terminal_prob):
    rewards, discounts, n, bootstrap = make_window(seed, batch, window, terminal_prob)
    got = nstep(*map(jnp.asarray, (rewards, discounts, n, bootstrap)))
    assert got.shape == (batch,) and got.dtype == jnp.float32
    np.testing.assert_allclose(
        got, ref_nstep(rewards, discounts, n, bootstrap), rtol=2e-5, atol=2e-5 * window
    )


@SETTINGS
@given(seed=seeds, batch=batches, window=windows)
def test_nstep_return_ignores_garbage_past_n(seed, batch, window):
    """Stale slots past n (anything, even NaN) never leak into the target."""
    rewards, discounts, n, bootstrap = make_window(seed, batch, window, 0.2)
    past = np.arange(window)[None, :] >= n[:, None]
    dirty_r = np.where(past, np.nan, rewards).astype(np.float32)
    dirty_d = np.where(past, 1e30, discounts).astype(np.float32)
    clean = nstep(*map(jnp.asarray, (rewards, discounts, n, bootstrap)))
    dirty = nstep(*map(jnp.asarray, (dirty_r, dirty_d, n, bootstrap)))
    np.testing.assert_array_equal(clean, dirty)


def test_nstep_return_named_cases():
    r = jnp.array([[1.0, 2.0, 3.0, 4.0]])
    g = 0.5
    d = jnp.full((1, 4), g)
    v = jnp.array([10.0])
    # n = 1: one-step TD target r_0 + d_0 V.
    np.testing.assert_allclose(targets.nstep_return(r, d, jnp.array([1]), v), [1.0 + g * 10.0])
    # n = n_max = T: the full window.
    full = 1 + g * 2 + g**2 * 3 + g**3 * 4 + g**4 * 10
    np.testing.assert_allclose(targets.nstep_return(r, d, jnp.array([4]), v), [full])
    # Terminal at step 1 (d_1 = 0): rewards up to and including step 1, no bootstrap at all.
    d_term = jnp.array([[g, 0.0, g, g]])
    for n in (2, 3, 4):
        np.testing.assert_allclose(
            targets.nstep_return(r, d_term, jnp.array([n]), jnp.array([1e6])), [1.0 + g * 2.0]
        )
    # ... but a window that stops before the terminal still bootstraps.
    np.testing.assert_allclose(targets.nstep_return(r, d_term, jnp.array([1]), v), [1.0 + g * 10.0])
    # Terminal at step 0: just r_0.
    d0 = jnp.array([[0.0, g, g, g]])
    np.testing.assert_allclose(targets.nstep_return(r, d0, jnp.array([4]), v), [1.0])


def test_nstep_return_changing_n_never_recompiles():
    # A fresh function: jit wrappers of the same function share one cache.
    f = jax.jit(lambda *args: targets.nstep_return(*args))
    rewards, discounts, _, bootstrap = make_window(0, 8, 16, 0.1)
    rng = np.random.default_rng(1)
    for n in (np.ones(8), np.full(8, 16), rng.integers(1, 17, 8), rng.integers(1, 17, 8)):
        n = jnp.asarray(n, jnp.int32)
        np.testing.assert_allclose(
            f(rewards, discounts, n, bootstrap),
            ref_nstep(rewards, discounts, np.asarray(n), bootstrap),
            rtol=2e-5,
            atol=1e-4,
        )
    assert f._cache_size() == 1
    # The same holds for the adaptive rule: n_max and decay are data too.
    g = jax.jit(lambda *args: targets.adaptive_n(*args))
    for n_max, decay in ((1, 10.0), (8, 100.0), (512, jnp.inf), (32, 1e5)):
        g(jnp.arange(8), jnp.int32(n_max), jnp.float32(decay))
    assert g._cache_size() == 1


def test_nstep_return_rejects_misuse():
    r = jnp.ones((3, 4))
    n = jnp.array([1, 2, 3])
    v = jnp.ones(3)
    with pytest.raises(AssertionError, match="rank"):
        targets.nstep_return(r[0], r[0], n, v)  # rewards [T] instead of [B, T]
    with pytest.raises(AssertionError, match="rank"):
        targets.nstep_return(r, r, n[:, None], v)  # n [B, 1]
    with pytest.raises(AssertionError, match="type"):
        targets.nstep_return(r.astype(jnp.int32), r, n, v)  # int rewards
    with pytest.raises(AssertionError, match="type"):
        targets.nstep_return(r, r, n.astype(jnp.float32), v)  # float n
    with pytest.raises(AssertionError, match="shape"):
        targets.nstep_return(r, r[:, :3], n, v)  # rewards / discounts disagree
    with pytest.raises(AssertionError):
        targets.nstep_return(r, r, n[:2], v)  # batch sizes disagree
    with pytest.raises(AssertionError):
        jax.jit(targets.nstep_return)(r, r, n.astype(jnp.float32), v)  # also at trace time


in_episode = jax.jit(targets.nstep_return_in_episode)


def make_episode_window(seed: int, batch: int, window: int, terminal_prob: float, gamma: float):
    """A window as buffer.sample returns it: no terminal before step n - 1 (n is clipped to the
    episode end), a terminal at n - 1 with ``terminal_prob``, anything past n (NaN included)."""
    rewards, _, n, bootstrap = make_window(seed, batch, window, 0.0, gamma)
    rng = np.random.default_rng(seed + 1)
    k = np.arange(window)[None, :]
    terminal_last = rng.random(batch) < terminal_prob
    terminated = (k == (n - 1)[:, None]) & terminal_last[:, None]
    terminated |= (k >= n[:, None]) & (rng.random((batch, window)) < 0.5)  # past n: ignored
    rewards = np.where(k >= n[:, None], np.nan, rewards).astype(np.float32)
    discounts = (gamma * (1.0 - terminated)).astype(np.float32)
    return rewards, discounts, n, bootstrap, terminal_last


@SETTINGS
@given(seed=seeds, batch=batches, window=windows, terminal_prob=st.sampled_from([0.0, 0.5, 1.0]),
       gamma=st.sampled_from([0.5, 0.97, 1.0]))
def test_nstep_return_in_episode_matches_reference(seed, batch, window, terminal_prob, gamma):
    rewards, discounts, n, bootstrap, terminal = make_episode_window(seed, batch, window,
                                                                     terminal_prob, gamma)
    got = in_episode(jnp.asarray(rewards), jnp.asarray(n), jnp.asarray(bootstrap), gamma,
                     jnp.asarray(terminal))
    assert got.shape == (batch,) and got.dtype == jnp.float32
    want = ref_nstep(rewards, discounts, n, bootstrap)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5 * window)
    general = nstep(*map(jnp.asarray, (np.nan_to_num(rewards), discounts, n, bootstrap)))
    np.testing.assert_allclose(got, general, rtol=2e-5, atol=2e-5 * window)


def test_nstep_return_in_episode_named_cases():
    r = jnp.array([[1.0, 2.0, 3.0, 4.0]])
    g, v = 0.5, jnp.array([10.0])
    no, yes = jnp.array([0.0]), jnp.array([1.0])
    # n = 1: r_0 + gamma V; a terminal at step 0: r_0 alone.
    np.testing.assert_allclose(targets.nstep_return_in_episode(r, jnp.array([1]), v, g, no), [6.0])
    np.testing.assert_allclose(targets.nstep_return_in_episode(r, jnp.array([1]), v, g, yes), [1.0])
    # n = n_max = T: the full window, then with a terminal at its last step.
    full = 1 + g * 2 + g**2 * 3 + g**3 * 4
    np.testing.assert_allclose(targets.nstep_return_in_episode(r, jnp.array([4]), v, g, no),
                               [full + g**4 * 10])
    np.testing.assert_allclose(targets.nstep_return_in_episode(r, jnp.array([4]), v, g, yes), [full])
    # A truncation at n - 1 is not a terminal: it bootstraps (from the final observation).
    np.testing.assert_allclose(targets.nstep_return_in_episode(r, jnp.array([2]), v, g, no),
                               [1 + g * 2 + g**2 * 10])
    # A terminal's bootstrap is never used, even a NaN one.
    np.testing.assert_allclose(
        targets.nstep_return_in_episode(r, jnp.array([4]), jnp.array([jnp.nan]), g, yes), [full])
    # n is data: one compiled program for every n.
    f = jax.jit(lambda *a: targets.nstep_return_in_episode(*a))
    for n in (1, 2, 3, 4):
        f(r, jnp.array([n]), v, g, no)
    assert f._cache_size() == 1
    with pytest.raises(AssertionError, match="type"):
        targets.nstep_return_in_episode(r, jnp.array([1.0]), v, g, no)  # float n
    with pytest.raises(AssertionError, match="rank"):
        targets.nstep_return_in_episode(r[0], jnp.array([1]), v, g, no)  # rewards [T]


def test_clip_n():
    got = targets.clip_n(jnp.array([5, 5, 1, 0, 3]), jnp.array([3, 8, 4, 2, 0]))
    np.testing.assert_array_equal(got, [3, 5, 1, 1, 1])
    assert got.dtype == jnp.int32


# --------------------------------------------------------------------------------------------
# Retrace
# --------------------------------------------------------------------------------------------


def make_retrace(seed: int, batch: int, window: int, terminal_prob: float, lam: float = 0.95):
    rng = np.random.default_rng(seed)
    rewards, discounts, n, _ = make_window(seed, batch, window, terminal_prob)
    q_taken = rng.normal(size=(batch, window)).astype(np.float32)
    v_next = rng.normal(size=(batch, window)).astype(np.float32)
    log_pi = np.log(rng.uniform(0.05, 1.0, size=(batch, window))).astype(np.float32)
    log_mu = np.log(rng.uniform(0.05, 1.0, size=(batch, window))).astype(np.float32)
    traces = np.asarray(targets.retrace_coefficients(log_pi, log_mu, lam))
    return q_taken, v_next, rewards, discounts, traces, n, log_pi, log_mu


@SETTINGS
@given(
    seed=seeds,
    batch=batches,
    window=windows,
    terminal_prob=st.sampled_from([0.0, 0.1, 0.3]),
)
def test_retrace_matches_reference(seed, batch, window, terminal_prob):
    q, v, r, d, c, n, _, _ = make_retrace(seed, batch, window, terminal_prob)
    got = retrace(*map(jnp.asarray, (q, v, r, d, c, n)))
    want = [ref.retrace_return(q[b], v[b], r[b], d[b], c[b], int(n[b])) for b in range(batch)]
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=5e-5 * window)


def test_retrace_coefficients():
    log_pi = jnp.log(jnp.array([0.1, 0.5, 0.9, 0.2]))
    log_mu = jnp.log(jnp.array([0.2, 0.5, 0.3, 0.0]))  # mu = 0: ratio inf, clipped to 1
    np.testing.assert_allclose(
        targets.retrace_coefficients(log_pi, log_mu, 0.9),
        0.9 * np.array([0.5, 1.0, 1.0, 1.0]),
        rtol=1e-6,
    )


@SETTINGS
@given(seed=seeds, batch=batches, window=windows)
def test_retrace_reduces_to_nstep_on_policy(seed, batch, window):
    """With traces 1 and V(s_{k+1}) = Q(s_{k+1}, a_{k+1}) (on-policy, deterministic pi) the
    corrections cancel and Retrace is the n-step return bootstrapped from V(s_n)."""
    q, v, r, d, c, n, _, _ = make_retrace(seed, batch, window, 0.1)
    c = np.ones_like(c)
    v = np.concatenate([q[:, 1:], v[:, -1:]], axis=1)
    bootstrap = v[np.arange(batch), n - 1]
    got = retrace(*map(jnp.asarray, (q, v, r, d, c, n)))
    want = nstep(*map(jnp.asarray, (r, d, n, bootstrap)))
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=5e-5 * window)


def test_retrace_named_cases():
    q, v, r, d, c, _, _, _ = make_retrace(3, 2, 5, 0.0)
    # n = 1 or zero traces: the one-step target r_0 + d_0 V(s_1).
    one_step = r[:, 0] + d[:, 0] * v[:, 0]
    np.testing.assert_allclose(
        targets.retrace_return(q, v, r, d, c, jnp.array([1, 1])), one_step, rtol=1e-6
    )
    np.testing.assert_allclose(
        targets.retrace_return(q, v, r, d, np.zeros_like(c), jnp.array([5, 3])), one_step, rtol=1e-6
    )
    # q_taken[:, 0] and traces[:, 0] do not matter.
    q2, c2 = q.copy(), c.copy()
    q2[:, 0], c2[:, 0] = 5.0, 0.0
    n = jnp.array([5, 4])
    np.testing.assert_allclose(
        targets.retrace_return(q, v, r, d, c, n),
        targets.retrace_return(q2, v, r, d, c2, n),
        atol=1e-5,
    )
    # Terminal at step 1: nothing after it counts.
    d3 = d.copy()
    d3[:, 1] = 0.0
    r3, v3 = r.copy(), v.copy()
    r3[:, 2:], v3[:, 1:] = 1e3, 1e3
    np.testing.assert_allclose(
        targets.retrace_return(q, v, r, d3, c, n),
        targets.retrace_return(q, v3, r3, d3, c, n),
        rtol=1e-6,
    )


@SETTINGS
@given(seed=seeds, batch=batches, window=windows, terminal_prob=st.sampled_from([0.0, 0.1, 0.3]))
def test_retrace_reach_matches_reference_and_retrace_weights(seed, batch, window, terminal_prob):
    """Against the loop reference; and it is Retrace's own weight: with Q = V = 0, rewards 1 and
    discounts 1 the Retrace target is the sum of the TD errors' weights, the reach."""
    _, _, _, _, c, n, _, _ = make_retrace(seed, batch, window, terminal_prob)
    got = np.asarray(jax.jit(targets.retrace_reach)(jnp.asarray(c), jnp.asarray(n)))
    want = [ref.retrace_reach(c[b], int(n[b])) for b in range(batch)]
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert np.all(got >= 1.0) and np.all(got <= n + 1e-5)
    zeros, ones = np.zeros_like(c), np.ones_like(c)
    np.testing.assert_allclose(retrace(*map(jnp.asarray, (zeros, zeros, ones, ones, c, n))), got,
                               rtol=1e-5)


def test_retrace_reach_named_cases():
    n = jnp.array([1, 3, 4, 4])
    # Every trace 1 (on-policy, lambda = 1): the window length, n = n_max included.
    np.testing.assert_allclose(targets.retrace_reach(jnp.ones((4, 4)), n), [1, 3, 4, 4])
    # Every trace 0, or n = 1: one step; traces[:, 0] never counts.
    c = jnp.zeros((4, 4)).at[:, 0].set(1.0)
    np.testing.assert_allclose(targets.retrace_reach(c, n), [1, 1, 1, 1])
    # A cut at step 2 (c_2 = 0): 1 + c_1, whatever follows (NaN past n or after the cut).
    c = jnp.array([[9.0, 0.5, 0.0, 1.0]] * 3 + [[9.0, 0.5, 0.5, jnp.nan]])
    np.testing.assert_allclose(targets.retrace_reach(c, jnp.array([1, 2, 4, 3])),
                               [1.0, 1.5, 1.5, 1.75])
    with pytest.raises(AssertionError):
        targets.retrace_reach(c, n.astype(jnp.float32))


def test_next_state_values_shift_inside_and_bootstrap_at_n_minus_1():
    v_window = jnp.array([[1.0, 2.0, 3.0, 4.0]] * 3)
    v_boot = jnp.array([10.0, 20.0, 30.0])
    got = np.asarray(targets.next_state_values(v_window, v_boot, jnp.array([1, 3, 4])))
    # n = 1: the bootstrap at step 0; n = 3: steps 0-1 shifted, bootstrap at step 2; n = T: the
    # bootstrap at the last step (what follows n - 1 is masked by retrace_return)
    np.testing.assert_array_equal(got[0, :1], [10.0])
    np.testing.assert_array_equal(got[1, :3], [2.0, 3.0, 20.0])
    np.testing.assert_array_equal(got[2], [2.0, 3.0, 4.0, 30.0])


def test_retrace_rejects_misuse():
    x = jnp.ones((2, 3))
    n = jnp.array([1, 3])
    with pytest.raises(AssertionError):
        targets.retrace_return(x, x, x, x, x[:, :2], n)
    with pytest.raises(AssertionError):
        targets.retrace_return(x, x, x.astype(jnp.int32), x, x, n)
    with pytest.raises(AssertionError):
        targets.retrace_return(x, x, x, x, x, n.astype(jnp.float32))
    with pytest.raises(AssertionError):
        targets.retrace_return(x[0], x[0], x[0], x[0], x[0], n)


# --------------------------------------------------------------------------------------------
# rlax as a second reference
# --------------------------------------------------------------------------------------------

RLAX_SETTINGS = settings(max_examples=25, deadline=None, print_blob=True)


def rlax_nstep(rewards, discounts, n, bootstrap):
    """Per-sample n with rlax's fixed-n routine: the "lambda mask trick".

    rlax computes (output index 0, arrays indexed from 0 = rlax's time 1)
    ``G_i = r_i + d_i ((1 - lam_i) v_i + lam_i G_{i+1})`` for i < N, starting from v_{N-1}, with the
    static N = T.  ``v_i`` is the value of s_{i+1}.  Setting ``lam_i = 1`` for ``i < n - 1`` and
    ``lam_i = 0`` for ``i >= n - 1`` makes G_{n-1} = r_{n-1} + d_{n-1} v_{n-1}, i.e. bootstrap at
    ``s_n`` from ``v[n - 1]``; what comes after step n - 1 is multiplied by 0.
    """
    window = rewards.shape[1]
    lam = (jnp.arange(window)[None, :] < (n[:, None] - 1)).astype(jnp.float32)
    v = jnp.broadcast_to(bootstrap[:, None], rewards.shape)

    def one(r, d, v, lam):
        return rlax.n_step_bootstrapped_returns(r, d, v, n=window, lambda_t=lam)[0]

    return jax.vmap(one)(rewards, discounts, v, lam)


rlax_nstep_jit = jax.jit(rlax_nstep)


@requires_rlax
@RLAX_SETTINGS
@given(
    seed=seeds,
    batch=rlax_batches,
    window=rlax_windows,
    terminal_prob=st.sampled_from([0.0, 0.2]),
)
def test_nstep_return_matches_rlax_lambda_mask(seed, batch, window, terminal_prob):
    rewards, discounts, n, bootstrap = make_window(seed, batch, window, terminal_prob)
    args = tuple(map(jnp.asarray, (rewards, discounts, n, bootstrap)))
    np.testing.assert_allclose(nstep(*args), rlax_nstep_jit(*args), rtol=1e-5, atol=1e-5 * window)


@requires_rlax
def test_rlax_lambda_mask_index_convention():
    """A bootstrap value placed only at v[n - 1] is the one that is used."""
    r = jnp.zeros((1, 5))
    d = jnp.ones((1, 5))
    for n in range(1, 6):
        v = jnp.zeros((1, 5)).at[0, n - 1].set(7.0)
        lam = (jnp.arange(5) < n - 1).astype(jnp.float32)
        got = rlax.n_step_bootstrapped_returns(r[0], d[0], v[0], n=5, lambda_t=lam)[0]
        assert float(got) == 7.0


def make_discrete(seed: int, batch: int, window: int, num_actions: int, terminal_prob: float):
    """Shared inputs over states s_0..s_T: Q tables, target policy, behaviour probabilities."""
    rng = np.random.default_rng(seed)
    rewards, discounts, _, _ = make_window(seed, batch, window, terminal_prob)
    q_table = rng.normal(size=(batch, window + 1, num_actions)).astype(np.float32)
    logits = rng.normal(size=(batch, window + 1, num_actions))
    pi = (np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)).astype(np.float32)
    actions = rng.integers(0, num_actions, size=(batch, window + 1)).astype(np.int32)
    mu = rng.uniform(0.05, 1.0, size=(batch, window + 1)).astype(np.float32)
    return rewards, discounts, q_table, pi, actions, mu


def ours_discrete(rewards, discounts, q_table, pi, actions, mu, lam, n):
    bi = np.arange(q_table.shape[0])[:, None]
    ti = np.arange(q_table.shape[1])[None, :]
    q_taken = q_table[bi, ti, actions][:, :-1]  # Q(s_k, a_k), k < T
    v_next = (pi * q_table).sum(-1)[:, 1:]  # E_pi Q(s_{k+1}, .), k < T
    log_pi = np.log(pi[bi, ti, actions][:, :-1])
    log_mu = np.log(mu[:, :-1])
    traces = targets.retrace_coefficients(jnp.asarray(log_pi), jnp.asarray(log_mu), lam)
    return retrace(
        *map(jnp.asarray, (q_taken, v_next.astype(np.float32), rewards, discounts, traces, n))
    )


@jax.jit
def rlax_discrete(rewards, discounts, q_table, pi, actions, mu, lam):
    """G_0 from rlax.retrace: q_tm1 = Q(s_0..s_{T-1}), q_t = Q(s_1..s_T), a_tm1 = a_0..a_{T-1},
    a_t = a_1..a_T (a_T only enters through E_pi Q(s_T)), pi_t/mu_t at s_1..s_T; the error at
    index 0 plus Q(s_0, a_0) is the target for (s_0, a_0)."""

    def one(r, d, q, p, a, m):
        err = rlax.retrace(q[:-1], q[1:], a[:-1], a[1:], r, d, p[1:], m[1:], lam, eps=0.0)
        return err[0] + q[0, a[0]]

    return jax.vmap(one)(rewards, discounts, q_table, pi, actions, mu)


@requires_rlax
@RLAX_SETTINGS
@given(
    seed=seeds,
    batch=rlax_batches,
    window=rlax_windows,
    num_actions=st.sampled_from([1, 3]),
    terminal_prob=st.sampled_from([0.0, 0.2]),
    lam=st.sampled_from([0.0, 0.5, 0.95, 1.0]),
)
def test_retrace_matches_rlax_discrete_full_window(
    seed, batch, window, num_actions, terminal_prob, lam
):
    data = make_discrete(seed, batch, window, num_actions, terminal_prob)
    ours = ours_discrete(*data, lam, jnp.full((batch,), window, jnp.int32))
    np.testing.assert_allclose(ours, rlax_discrete(*data, lam), rtol=2e-5, atol=5e-5 * window)


@requires_rlax
@RLAX_SETTINGS
@given(
    seed=seeds,
    batch=st.sampled_from([1, 3]),
    window=st.sampled_from([1, 4, 7]),
    lam=st.sampled_from([0.5, 1.0]),
)
def test_retrace_matches_rlax_discrete_per_sample_n(seed, batch, window, lam):
    """A per-sample n equals rlax on the window cut to its first n steps."""
    data = make_discrete(seed, batch, window, 3, 0.0)
    n = np.random.default_rng(seed + 1).integers(1, window + 1, size=(batch,)).astype(np.int32)
    ours = ours_discrete(*data, lam, jnp.asarray(n))
    rewards, discounts, q_table, pi, actions, mu = data
    for b in range(batch):
        k = int(n[b])
        cut = (
            rewards[b : b + 1, :k],
            discounts[b : b + 1, :k],
            q_table[b : b + 1, : k + 1],
            pi[b : b + 1, : k + 1],
            actions[b : b + 1, : k + 1],
            mu[b : b + 1, : k + 1],
        )
        np.testing.assert_allclose(
            ours[b], rlax_discrete(*cut, lam)[0], rtol=2e-5, atol=5e-5 * window
        )


@jax.jit
def rlax_continuous(q, v, r, d, log_pi, log_mu, lam):
    def one(q, v, r, d, lp, lm):
        err = rlax.retrace_continuous(q, q[1:], v, r, d, lp[1:] - lm[1:], lam)
        return err[0] + q[0]

    return jax.vmap(one)(q, v, r, d, log_pi, log_mu)


@requires_rlax
@RLAX_SETTINGS
@given(
    seed=seeds,
    batch=rlax_batches,
    window=rlax_windows,
    terminal_prob=st.sampled_from([0.0, 0.2]),
    lam=st.sampled_from([0.5, 0.95, 1.0]),
)
def test_retrace_matches_rlax_continuous(seed, batch, window, terminal_prob, lam):
    """rlax.retrace_continuous: q_tm1 = Q(s_k, a_k) for k < T, q_t = the same from k = 1,
    v_t = V(s_{k+1}), log_rhos = log pi - log mu from k = 1; error[0] + q_tm1[0] is G_0."""
    q, v, r, d, c, _, log_pi, log_mu = make_retrace(seed, batch, window, terminal_prob, lam)
    n = jnp.full((batch,), window, jnp.int32)
    ours = retrace(*map(jnp.asarray, (q, v, r, d, c)), n)
    theirs = rlax_continuous(*map(jnp.asarray, (q, v, r, d, log_pi, log_mu)), lam)
    np.testing.assert_allclose(ours, theirs, rtol=2e-5, atol=5e-5 * window)
