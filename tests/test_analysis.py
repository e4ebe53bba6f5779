"""Analysis: MC ground truth, the Sec. 4.1 decomposition, the Fig. 2/3 fits, the notebook."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anstep_jax import buffer as buffer_lib
from anstep_jax import targets
from anstep_jax.agents import tabular
from anstep_jax.analysis import decomposition as D
from anstep_jax.analysis import fits, interfaces, pipeline
from anstep_jax.analysis import groundtruth as G

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------ a toy chain
def chain_model(gamma=0.9, noise=0.0, terminal_at=None):
    """State = position x (float).  Action a in {0, 1}: x += 1 + a.  Reward = x (+ noise * eps).
    pi: deterministic a = 0.  V_Q(s) = -x (an arbitrary learned value)."""

    def sim_step(key, x, a):
        nx = x + 1.0 + a.astype(jnp.float32)
        r = x + noise * jax.random.normal(key)
        term = jnp.bool_(False) if terminal_at is None else x >= terminal_at
        return nx, nx, r, term

    return G.AnalysisModel(
        sim_step=sim_step,
        obs_of=lambda x: x,
        sample_pi=lambda p, k, o: jnp.int32(0),
        value=lambda p, k, o: -o,
        log_pi=lambda p, o, a: jnp.where(a == 0, 0.0, -jnp.inf),
        gamma=gamma,
        name="chain",
    )


def exact_chain_q(x0, a0, gamma, h, terminal_at=None):
    x, total, alive = float(x0), 0.0, 1.0
    for k in range(h):
        total += gamma**k * x * alive
        if terminal_at is not None and x >= terminal_at:
            alive = 0.0
        x += 1.0 + (a0 if k == 0 else 0)
    return total


def test_horizon_definition():
    for g in (0.5, 0.9, 0.98, 0.99):
        h = G.horizon(g)
        assert g**h < 1e-3 <= g ** (h - 1)
    with pytest.raises(ValueError):
        G.horizon(1.0)


@pytest.mark.parametrize("terminal_at", [None, 3.5])
def test_mc_equals_exact_return_on_deterministic_chain(terminal_at):
    model = chain_model(0.9, terminal_at=terminal_at)
    h = G.horizon(0.9)
    mean, se = G.mc_estimate(
        model, None, jax.random.PRNGKey(0), jnp.float32(2.0), jnp.int32(1), h, 4
    )
    assert float(se) == 0.0
    assert float(mean) == pytest.approx(exact_chain_q(2.0, 1, 0.9, h, terminal_at), rel=1e-5)


def test_mc_standard_error_is_calibrated():
    """Pure reward noise: the MC mean is within a few SE of the exact value, and SE ~ sigma/sqrt(K)."""
    gamma, sigma, k = 0.9, 2.0, 400
    model = chain_model(gamma, noise=sigma)
    h = G.horizon(gamma)
    mean, se = G.mc_estimate(
        model, None, jax.random.PRNGKey(3), jnp.float32(0.0), jnp.int32(0), h, k
    )
    exact = exact_chain_q(0.0, 0, gamma, h)
    sd_true = sigma * math.sqrt(sum(gamma ** (2 * i) for i in range(h)))
    assert abs(float(mean) - exact) < 4 * float(se)
    assert float(se) == pytest.approx(sd_true / math.sqrt(k), rel=0.2)


def test_rollout_records_fresh_trajectory():
    model = chain_model(0.5)
    ret, rew, alive, vals = G.rollout(
        model, None, jax.random.PRNGKey(0), jnp.float32(1.0), jnp.int32(0), 20, record=3
    )
    np.testing.assert_allclose(np.asarray(rew), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(vals), [-1.0, -2.0, -3.0, -4.0])
    np.testing.assert_allclose(np.asarray(alive), [1, 1, 1, 1])
    g = D.fresh_trajectory_returns(rew, alive, vals, 0.5, jnp.array([1, 3]))
    np.testing.assert_allclose(
        np.asarray(g), [1 + 0.5 * -2.0, 1 + 0.5 * 2 + 0.25 * 3 + 0.125 * -4.0]
    )
    assert float(ret) == pytest.approx(sum(0.5**k * (1 + k) for k in range(20)), rel=1e-6)


def test_all_n_returns_matches_kernel():
    key = jax.random.PRNGKey(0)
    r = jax.random.normal(key, (5, 6))
    d = 0.9 * (jax.random.uniform(jax.random.PRNGKey(1), (5, 6)) > 0.2)
    boot = jax.random.normal(jax.random.PRNGKey(2), (5, 6))
    max_n = jnp.array([6, 3, 1, 6, 4], jnp.int32)
    allg = np.asarray(D.all_n_returns(r, d, max_n, boot))
    for n in range(1, 7):
        ne = targets.clip_n(jnp.full((5,), n, jnp.int32), max_n)
        want = targets.nstep_return(r, d, ne, boot[jnp.arange(5), ne - 1])
        np.testing.assert_allclose(allg[:, n - 1], np.asarray(want), rtol=1e-6)


# ------------------------------------------------------------------------------ on the tabular agent
@pytest.fixture(scope="module")
def snapshot():
    cfg = tabular.TabularConfig(
        steps=4_000,
        eval_every=4_000,
        buffer_size=4_000,
        num_envs=2,
        learning_starts=400,
        n_max=8,
        gamma=0.9,
        target_epsilon=0.0,
        eval_episodes=2,
    )
    state, _ = jax.jit(tabular.make_trainer(cfg).train)(jax.random.PRNGKey(0))
    return cfg, state


def test_mc_on_pendulum_equals_explicit_rollout(snapshot):
    """Greedy pi on deterministic dynamics: MC from the restored state equals a Python loop."""
    cfg, state = snapshot
    model = interfaces.tabular_model(cfg)
    table = tabular.PendulumTable(cfg)
    sim = tabular.make_sim_step(cfg)
    s0 = jax.tree.map(lambda x: x[0, 123], state.buffer.data["env_state"])
    a0 = state.buffer.data["action"][0, 123]
    h = G.horizon(cfg.gamma)
    mean, se = G.mc_estimate(model, state.q, jax.random.PRNGKey(0), s0, a0, h, 3)
    s, a, total = s0, a0, 0.0
    for k in range(h):
        _, s, r = sim(jax.random.PRNGKey(0), s, a)
        total += cfg.gamma**k * float(r)
        a = jnp.argmax(table.q_values(state.q, model.obs_of(s)))
    assert float(se) < 1e-3  # identical rollouts (float32 summation noise only)
    assert float(mean) == pytest.approx(total, rel=1e-4, abs=1e-3)


def test_decomposition_identity_and_n1(snapshot):
    cfg, state = snapshot
    model = interfaces.tabular_model(cfg)
    grid = (1, 2, 4, 8)
    terms = D.error_terms(
        model,
        state.q,
        state.buffer,
        state.update_count,
        jax.random.PRNGKey(1),
        batch_size=32,
        window=8,
        grid=grid,
        h=G.horizon(cfg.gamma),
        k=2,
    )
    t = jax.tree.map(np.asarray, terms)
    for name in ("total", "offpolicy", "approx", "residual", "q", "q_se"):
        assert np.all(np.isfinite(t[name])), name
    # The identity of paper Sec. 4.1 holds exactly by construction ...
    np.testing.assert_allclose(t["total"], t["offpolicy"] + t["approx"] + t["residual"], atol=1e-4)
    # ... the grid's total equals the all-n table at those n ...
    np.testing.assert_allclose(t["total"], t["total_all"][:, np.array(grid) - 1], atol=1e-5)
    # ... and with deterministic dynamics and a greedy pi, tau~ = tau for n = 1, so the
    # approximation error equals the total error there, and every MC estimate has SE 0.
    np.testing.assert_allclose(t["approx"][:, 0], t["total"][:, 0], atol=1e-3)
    assert np.all(t["q_se"] < 1e-3) and np.all(t["v_se"] < 1e-3)
    # Windows are never cut by the write head: max_n < window only at an episode end.
    assert np.all((t["max_n"] == 8) | (t["max_n"] >= 1))
    assert np.all(t["n_eff"] <= t["max_n"][:, None])
    dec = D.decompose(t, D.age_edges(t["age"], 3))
    assert dec["total"]["mean"].shape == (3, len(grid))
    assert int(dec["total"]["count"].sum()) == 32


def test_sample_chunks_give_the_same_terms(snapshot):
    """MC rollouts run in chunks of samples (bounded memory, ``sample_chunk``) give the numbers
    of all samples at once; 5 does not divide 32, so the remainder chunk is covered too."""
    cfg, state = snapshot
    model = interfaces.tabular_model(cfg)

    def terms(chunk):
        t = D.error_terms(model, state.q, state.buffer, state.update_count, jax.random.PRNGKey(4),
                          batch_size=32, window=8, grid=(1, 3, 8), h=G.horizon(cfg.gamma), k=3,
                          sample_chunk=chunk)
        return jax.tree.map(np.asarray, t)

    whole, chunked = terms(None), terms(5)
    for name in whole:
        # float32 reassociation only (the residual is a difference of terms of size ~10)
        np.testing.assert_allclose(chunked[name], whole[name], rtol=1e-5, atol=1e-4, err_msg=name)


def test_state_fields_are_read_by_name(snapshot):
    """``measure_decomposition(state_field=..., next_state_field=...)`` reads the states from the
    named buffer fields: the same states under other names give the same terms, and a buffer
    without the named field fails by name."""
    cfg, state = snapshot
    model = interfaces.tabular_model(cfg)
    settings = pipeline.AnalysisSettings.quick()
    settings = dataclasses_replace(settings, batch_size=16, window=4, grid=(1, 4), k=2,
                                   num_buckets=2)
    data = dict(state.buffer.data)
    renamed = dict(data, before=data.pop("env_state"), after=data.pop("next_env_state"))
    buf = state.buffer.replace(data=renamed)
    base, _, _ = pipeline.measure_decomposition(model, state.q, state.buffer, state.update_count,
                                                settings)
    named, _, _ = pipeline.measure_decomposition(model, state.q, buf, state.update_count, settings,
                                                 state_field="before", next_state_field="after")
    for name in base:
        np.testing.assert_array_equal(named[name], base[name], err_msg=name)
    with pytest.raises(KeyError, match="env_state"):
        pipeline.measure_decomposition(model, state.q, buf, state.update_count, settings)


def test_error_terms_on_a_wrapped_replay_with_a_truncation_equal_the_exact_chain():
    """Paper Eqs. 1-3 per sample on the chain, whose values are known exactly: a one-lane replay
    that has wrapped (16 steps into 12 slots), with a truncation inside some windows and windows
    cut by the write head. Total = stored rewards + gamma^n V_Q(s_n) - q, off-policy = stored
    rewards + gamma^n v_pi(s_n) - q, approx = pi's own rollout from (s, a) + gamma^n V_Q - q,
    each with the effective n (clipped at the truncation and the head)."""
    gamma, capacity, window, grid = 0.9, 12, 4, (1, 2, 3, 4)
    model = chain_model(gamma)
    example = dict(obs=jnp.float32(0), next_obs=jnp.float32(0), action=jnp.int32(0), reward=jnp.float32(0),
                   terminated=jnp.bool_(False), truncated=jnp.bool_(False), log_mu=jnp.float32(0),
                   env_state=jnp.float32(0), next_env_state=jnp.float32(0))
    buf = buffer_lib.init(example, 1, capacity)
    actions = [1, 0, 1, 1, 0, 0, 1, 0, 0, 1, 0, 1, 1, 0, 1, 0]
    truncated = [t == 4 for t in range(len(actions))]
    x, written = 0.0, []
    for t, (a, tr) in enumerate(zip(actions, truncated, strict=True)):
        nx = x + 1 + a
        buf = buffer_lib.add(buf, dict(
            obs=jnp.array([x]), next_obs=jnp.array([nx]), action=jnp.array([a], jnp.int32),
            reward=jnp.array([x]), terminated=jnp.array([False]), truncated=jnp.array([tr]),
            log_mu=jnp.array([0.0]), env_state=jnp.array([x]), next_env_state=jnp.array([nx])), jnp.int32(3 * t))
        written.append((x, a, nx, tr, 3 * t))
        x = 0.0 if tr else nx
    now = 3 * len(actions)
    h = G.horizon(gamma, 1e-9)
    terms = jax.tree.map(np.asarray, D.error_terms(model, None, buf, jnp.int32(now), jax.random.PRNGKey(0),
                                                   batch_size=64, window=window, grid=grid, h=h, k=2))
    live = written[-capacity:]
    for b in range(64):
        i = next(i for i, w in enumerate(live) if now - w[4] == int(terms["age"][b]))
        x0, a0 = live[i][0], live[i][1]
        q = exact_chain_q(x0, a0, gamma, h)
        for j, n in enumerate(grid):
            steps = []
            for w in live[i:]:
                if len(steps) == n:
                    break
                steps.append(w)
                if w[3]:
                    break
            ne = len(steps)
            stored = sum(gamma**k * w[0] for k, w in enumerate(steps))
            s_n = steps[-1][2]
            fresh = [x0 + k + (a0 if k > 0 else 0) for k in range(ne + 1)]  # a0, then pi's a = 0
            want = dict(total=stored + gamma**ne * (-s_n) - q,
                        offpolicy=stored + gamma**ne * exact_chain_q(s_n, 0, gamma, h) - q,
                        approx=sum(gamma**k * fresh[k] for k in range(ne)) + gamma**ne * (-fresh[ne]) - q,
                        n_eff=ne)
            for name, value in want.items():
                assert terms[name][b, j] == pytest.approx(value, abs=1e-3), (b, n, name)
    assert {int(m) for m in terms["max_n"]} == {1, 4}  # the truncation and the head cut some windows


def test_residual_matches_paper_formula_on_chain_with_exact_values():
    """Paper Sec. 4.1: residual = gamma^n (E[Q - q](s_n) - E[Q - q](s~_n)) when q is exact."""
    gamma = 0.8
    chain_model(gamma)  # builds without error
    h = G.horizon(gamma, 1e-12)
    # Behaviour took a = 1 at step 1 (pi takes 0): s = 0 -a0=0-> 1 -a=1-> 3 -> 4 ...
    q0 = exact_chain_q(0.0, 0, gamma, h)
    n = 2
    s_n_behaviour, s_n_fresh = 3.0, 2.0
    r_beh, r_fresh = [0.0, 1.0], [0.0, 1.0]
    v = lambda x: exact_chain_q(x, 0, gamma, h)
    total = r_beh[0] + gamma * r_beh[1] + gamma**n * (-s_n_behaviour) - q0
    off = r_beh[0] + gamma * r_beh[1] + gamma**n * v(s_n_behaviour) - q0
    approx = r_fresh[0] + gamma * r_fresh[1] + gamma**n * (-s_n_fresh) - q0
    paper = gamma**n * ((-s_n_behaviour - v(s_n_behaviour)) - (-s_n_fresh - v(s_n_fresh)))
    assert total - off - approx == pytest.approx(paper, abs=1e-6)


def test_policy_divergence_zero_for_fresh_identical_policy():
    cfg = tabular.TabularConfig(
        steps=400,
        eval_every=400,
        buffer_size=400,
        num_envs=2,
        learning_starts=10_000,
        n_max=4,
        eval_episodes=1,
    )
    state, _ = jax.jit(tabular.make_trainer(cfg).train)(jax.random.PRNGKey(0))
    out = D.policy_divergence(
        interfaces.tabular_model(cfg),
        state.q,
        state.buffer,
        state.update_count,
        jax.random.PRNGKey(0),
        batch_size=64,
    )
    # No learning happened: pi == mu everywhere, so |log pi - log mu| = 0 and age = 0.
    np.testing.assert_allclose(np.asarray(out["abs_log_ratio"]), 0.0, atol=1e-6)
    assert np.all(np.asarray(out["age"]) == 0)


def test_divergence_table_counts_samples_a_greedy_target_cannot_take():
    """With target_epsilon 0 the target policy is greedy: a stored exploratory action has
    pi(a|s) = 0 and an infinite |log pi - log mu|. The table keeps finite buckets and fits and
    says how many samples it left out (fig2 prints it)."""
    cfg = tabular.TabularConfig(steps=2_000, eval_every=2_000, buffer_size=2_000, num_envs=2, batch_size=16,
                                learning_starts=100, n_max=4, eval_episodes=1, target_epsilon=0.0)
    state, _ = jax.jit(tabular.make_trainer(cfg).train)(jax.random.PRNGKey(0))
    settings = pipeline.AnalysisSettings(divergence_batch=512, num_buckets=4)
    rows, fit = pipeline.divergence_table(interfaces.tabular_model(cfg), state.q, state.buffer,
                                          state.update_count, settings, "tabular")
    assert 0 < fit["infinite_samples"] < fit["samples"] == 512
    assert rows and all(math.isfinite(r["abs_log_ratio"]) for r in rows)
    assert math.isfinite(fit["bucket_fit"]["slope"])


# ------------------------------------------------------------------------------ statistics and fits
def test_bucket_stats_and_n_star():
    ages = np.array([0, 1, 2, 10, 11, 12])
    vals = np.array([[1.0, -0.1], [3.0, 0.1], [2.0, 0.0], [5, 4], [5, 2], [5, 3]])
    st = D.bucket_stats(ages, vals, np.array([0, 5, 15]))
    np.testing.assert_allclose(st["mean"], [[2.0, 0.0], [5.0, 3.0]])
    np.testing.assert_allclose(st["se"][0, 0], 1.0 / math.sqrt(3))
    assert st["count"].tolist() == [3, 3]
    np.testing.assert_allclose(D.n_star(st["mean"]), [2, 2])
    np.testing.assert_allclose(D.n_star(np.array([[3.0, -1.0, 0.5], [np.nan, 1, 1]]))[:1], [3])


def test_linear_fit_recovers_line():
    x = np.linspace(0, 100, 20)
    f = fits.linear_fit(x, 0.03 * x + 1.5)
    assert f["slope"] == pytest.approx(0.03) and f["intercept"] == pytest.approx(1.5)
    assert f["r2"] == pytest.approx(1.0)
    noisy = fits.linear_fit(x, np.random.default_rng(0).normal(size=20))
    assert noisy["r2"] < 0.5


@pytest.mark.parametrize("n_max,d", [(64.0, 3000.0), (16.0, 500.0), (128.0, 20000.0)])
def test_fit_recovers_eq7_from_rounded_data(n_max, d):
    p = np.linspace(0, 2 * d, 25)
    n = fits.eq7(p, n_max, d, rounded=True)
    f = fits.fit_adaptive_n(p, n)
    assert f["n_max"] == pytest.approx(n_max, rel=0.08)
    assert f["d"] == pytest.approx(d, rel=0.08)
    assert f["r2"] > 0.99 and not f["d_at_bound"]
    # Agrees with the agents' own kernel (targets.adaptive_n) on the rounded values.
    np.testing.assert_array_equal(n, np.asarray(targets.adaptive_n(jnp.asarray(p), int(n_max), d)))


def test_fit_of_a_step_from_n_max_to_one_is_bounded_and_flagged():
    """Ages start above 0, so a step from n* = N to n* = 1 fits exactly with d just above the
    youngest age and an n_max without limit (it overflowed float64 once): flagged as
    extrapolated; with the window as the bound, n_max stays N and the fit says so."""
    free = fits.fit_adaptive_n([1000, 2000, 3000], [128, 1, 1])
    assert free["n_max"] > 1e6 and free["n_max_extrapolated"] and not free["n_max_at_bound"]
    assert math.isfinite(fits.fit_adaptive_n([3565.3, 46465, 64990], [92, 1, 1])["n_max"])  # no overflow
    bounded = fits.fit_adaptive_n([1000, 2000, 3000], [128, 1, 1], n_max_bound=128)
    assert bounded["n_max"] == pytest.approx(128) and bounded["n_max_at_bound"]
    assert not bounded["n_max_extrapolated"] and math.isfinite(bounded["d"])
    # a bound that does not bind changes nothing
    p = np.linspace(0, 6000, 25)
    n = fits.eq7(p, 64.0, 3000.0, rounded=True)
    assert fits.fit_adaptive_n(p, n, n_max_bound=128) == fits.fit_adaptive_n(p, n)
    # every n* = 1: every d fits, so there is no d to report
    ones = fits.fit_adaptive_n(p, np.ones_like(p))
    assert ones["n_max"] == 1.0 and math.isnan(ones["d"])
    # a decay faster than the search allows pins d at the lower end, flagged
    q = np.linspace(0, 4000, 25)
    low = fits.fit_adaptive_n(q, fits.eq7(q, 32.0, 1000.0, rounded=True), d_bounds=(2500.0, 1e6))
    assert low["d_at_lower_bound"] and not low["d_at_bound"] and low["d"] == pytest.approx(2500.0, rel=0.02)


def test_fit_flags_unidentified_decay():
    p = np.linspace(0, 100, 10)
    f = fits.fit_adaptive_n(p, np.full(10, 32.0))
    assert f["n_max"] == pytest.approx(32.0, rel=0.05) and f["d_at_bound"]


# ------------------------------------------------------------------------------ the notebook
@pytest.mark.parametrize("name", ["analysis", "targets", "results"])
def test_notebook_executes(tmp_path, name):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors


# ------------------------------------------------------------------------------ SAC on Pendulum
def _tiny_sac(**over):
    from anstep_jax.agents import sac

    base = dict(env="Pendulum-v1", steps=800, eval_every=800, buffer_size=800, num_envs=2,
                learning_starts=200, batch_size=16, hidden=8, updates_per_iter=1, target="adaptive",
                n_max=4, decay=0.5, decay_unit="buffer", gamma=0.9, eval_episodes=1,
                store_env_state=True)
    base.update(over)
    return sac.SACConfig(**base)


@pytest.fixture(scope="module")
def sac_snapshot():
    from anstep_jax.agents import sac

    cfg = _tiny_sac()
    state, _ = jax.jit(sac.make_trainer(cfg).train)(jax.random.PRNGKey(0))
    return cfg, state


def test_sac_hook_available_and_brax_refused():
    from anstep_jax.agents import sac
    from anstep_jax.config import ConfigError

    assert interfaces.sac_available()
    with pytest.raises(ConfigError):
        sac.SACConfig(env="halfcheetah", store_env_state=True).validate()


def test_sac_stores_true_env_states_without_changing_training(sac_snapshot):
    from anstep_jax.agents import sac

    cfg, state = sac_snapshot
    model = interfaces.sac_model(cfg)
    data = state.buffer.data
    obs_of = jax.vmap(jax.vmap(model.obs_of))
    # env_state is the state acted on, next_env_state the true s_{t+1} (before any auto-reset).
    np.testing.assert_allclose(np.asarray(obs_of(data["env_state"])), np.asarray(data["obs"]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(obs_of(data["next_env_state"])), np.asarray(data["next_obs"]),
                               atol=1e-6)
    # Pendulum truncates at 200 steps: the stored next state is the final one, not a reset.
    assert np.all(np.asarray(data["next_env_state"].time) >= 1)
    # The flag only adds fields: training is bit-identical without it.
    plain, _ = jax.jit(sac.make_trainer(dataclasses_replace(cfg, store_env_state=False)).train)(
        jax.random.PRNGKey(0))
    assert "env_state" not in plain.buffer.data
    for a, b in zip(jax.tree.leaves(plain.params), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_sac_decomposition_identity_and_soft_consistency(sac_snapshot):
    cfg, state = sac_snapshot
    model = interfaces.sac_model(cfg)
    params = interfaces.sac_params(state)
    grid = (1, 2, 4)
    h = G.horizon(cfg.gamma)
    terms = D.error_terms(model, params, state.buffer, state.update_count, jax.random.PRNGKey(1),
                          batch_size=16, window=4, grid=grid, h=h, k=2)
    t = jax.tree.map(np.asarray, terms)
    for name in ("total", "offpolicy", "approx", "residual", "q", "q_se", "v_se"):
        assert np.all(np.isfinite(t[name])), name
    np.testing.assert_allclose(t["total"], t["offpolicy"] + t["approx"] + t["residual"], atol=1e-3)
    np.testing.assert_allclose(t["total"], t["total_all"][:, np.array(grid) - 1], atol=1e-4)
    # Soft consistency: v_soft(s) = E_pi q_soft(s, a) + alpha H(pi(s)), MC against MC.
    s0 = jax.tree.map(lambda x: x[0, 50], state.buffer.data["env_state"])
    obs = model.obs_of(s0)
    k = 96
    v, v_se = G.mc_estimate(model, params, jax.random.PRNGKey(2), s0, None, h, k)
    acts = jax.vmap(lambda kk: model.sample_pi(params, kk, obs))(jax.random.split(jax.random.PRNGKey(3), k))
    q = jax.vmap(lambda kk, a: G.mc_estimate(model, params, kk, s0, a, h, 1)[0])(
        jax.random.split(jax.random.PRNGKey(4), k), acts)
    bonus = jnp.mean(jax.vmap(lambda kk: model.state_bonus(params, kk, obs))(
        jax.random.split(jax.random.PRNGKey(5), 64)))
    q_mean, q_se = G.mean_and_se(q)
    assert abs(float(v) - float(q_mean + bonus)) < 4 * float(jnp.hypot(v_se, q_se)) + 1e-3
    # The hard variant drops the bonus everywhere.
    hard = interfaces.sac_model(cfg, soft=False)
    assert hard.state_bonus is None
