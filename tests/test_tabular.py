"""Tabular Q-learning on discretised Pendulum-v1: discretisation, the table update, the trainer."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from anstep_jax import cli
from anstep_jax.agents import tabular
from anstep_jax.agents.common import TargetParams
from anstep_jax.config import ConfigError

SMALL = dict(
    steps=2_000,
    eval_every=1_000,
    buffer_size=2_000,
    num_envs=2,
    batch_size=16,
    learning_starts=200,
    eval_episodes=2,
    n_max=8,
)


def obs_of(theta, thdot):
    return jnp.array([math.cos(theta), math.sin(theta), thdot], jnp.float32)


def test_state_index_corners_and_range():
    nb, nv = 5, 4
    assert int(tabular.state_index(obs_of(-math.pi + 1e-4, -8.0), nb, nv)) == 0
    assert int(tabular.state_index(obs_of(math.pi - 1e-4, 8.0), nb, nv)) == nb * nv - 1
    assert int(tabular.state_index(obs_of(0.0, 0.1), nb, nv)) == 2 * nv + 2
    key = jax.random.PRNGKey(0)
    th = jax.random.uniform(key, (500,), minval=-10, maxval=10)
    obs = jnp.stack([jnp.cos(th), jnp.sin(th), jnp.linspace(-20, 20, 500)], -1)
    idx = np.asarray(tabular.state_index(obs, nb, nv))
    assert idx.min() >= 0 and idx.max() < nb * nv


def test_table_update_averages_duplicates():
    q = jnp.zeros((3, 2))
    s = jnp.array([0, 0, 1])
    a = jnp.array([1, 1, 0])
    g = jnp.array([2.0, 4.0, -1.0])
    out = np.asarray(tabular.table_update(q, s, a, g, 0.5))
    assert out[0, 1] == pytest.approx(0.5 * 3.0)  # mean target 3
    assert out[1, 0] == pytest.approx(-0.5)
    assert out[2].tolist() == [0.0, 0.0] and out[0, 0] == 0.0


def test_epsilon_greedy_probs_sum_to_one():
    p = tabular.epsilon_greedy_probs(jnp.array([[1.0, 3.0, 2.0]]), 0.3)
    np.testing.assert_allclose(np.asarray(p), [[0.1, 0.8, 0.1]], rtol=1e-6)


@pytest.mark.parametrize("target", ["nstep", "adaptive", "retrace"])
def test_trainer_runs_and_reports(target):
    cfg = tabular.TabularConfig(target=target, **SMALL)
    trainer = tabular.make_trainer(cfg)
    state, m = jax.jit(trainer.train)(jax.random.PRNGKey(0))
    for k in (
        "env_steps",
        "updates",
        "eval_return",
        "train_return",
        "mean_n_effective",
        "mean_policy_age",
        "loss",
        "q_mean",
        "finite",
    ):
        assert k in m, k
    assert bool(np.all(np.asarray(m["finite"])))
    assert int(m["env_steps"][-1]) == cfg.steps
    # One update per learning iteration: the update counter is the policy-age clock.
    learning_iters = cfg.steps // cfg.num_envs - cfg.learning_starts // cfg.num_envs
    assert int(state.update_count) == learning_iters * cfg.updates_per_iter
    assert int(m["updates"][-1]) == int(state.update_count)
    # Stored simulator states match the stored observations.
    d = state.buffer.data
    th = np.asarray(d["env_state"].theta)
    np.testing.assert_allclose(np.cos(th), np.asarray(d["obs"][..., 0]), atol=1e-5)
    thn = np.asarray(d["next_env_state"].theta)
    np.testing.assert_allclose(np.sin(thn), np.asarray(d["next_obs"][..., 1]), atol=1e-5)
    assert np.all(np.asarray(d["log_mu"]) <= 0)
    assert float(np.max(np.asarray(m["mean_n_effective"]))) <= cfg.window
    # The reach of a target: its n for n-step and adaptive; Retrace's traces leave 1 to n steps.
    reach, n_eff = np.asarray(m["mean_trace_reach"]), np.asarray(m["mean_n_effective"])
    if target == "retrace":
        assert np.all(reach[-1] >= 1.0) and np.all(reach <= n_eff + 1e-5) and np.any(reach < n_eff - 1e-3)
    else:
        np.testing.assert_array_equal(reach, n_eff)


def test_variants_share_one_program_and_vmap_over_seeds():
    cfg = tabular.TabularConfig(target="adaptive", **SMALL)
    trainer = tabular.make_trainer(cfg, window=8)
    variants = TargetParams(n_max=jnp.array([1, 8], jnp.int32), decay=jnp.array([jnp.inf, 100.0]))
    f = jax.jit(jax.vmap(trainer.train))
    _, m = f(jax.random.split(jax.random.PRNGKey(1), 2), variants)
    n_eff = np.asarray(m["mean_n_effective"])[:, -1]
    assert n_eff[0] == pytest.approx(1.0)
    assert n_eff[1] > 1.0


def test_validation_errors():
    with pytest.raises(ConfigError):
        tabular.TabularConfig(env="CartPole-v1").validate()
    with pytest.raises(ConfigError):
        tabular.TabularConfig(alpha=0.0).validate()
    with pytest.raises(ConfigError):
        tabular.TabularConfig(num_actions=1).validate()
    with pytest.raises(ConfigError):
        tabular.TabularConfig(buffer_size=64, num_envs=4, n_max=32).validate()


def test_load_run_restores_the_trainers_state_and_continues_the_run_exactly(tmp_path):
    """``run.load_run``: config.json rebuilt, the checkpoint restored as the trainer's own state
    type, rows labelled as run.py orders them; running the next chunk from the loaded state
    gives that chunk's evaluation returns as the run itself wrote them."""
    import csv

    from anstep_jax import run as run_lib

    out = tmp_path / "r"
    cfg = tabular.TabularConfig(target="adaptive", seeds=2, checkpoint_every=1, out=str(out), progress=False,
                                **SMALL)
    run_lib.run("tabular", cfg, tabular.make_trainer)
    loaded = run_lib.load_run(out, step=1)
    assert type(loaded.state) is tabular.TabularState and loaded.step == 1
    assert loaded.seeds == [0, 1] and len(set(loaded.labels)) == 1
    plain, _ = run_lib.restore_checkpoint(out, step=1)
    np.testing.assert_array_equal(np.asarray(loaded.state.q), np.asarray(plain["q"]))
    _, metrics = jax.jit(jax.vmap(loaded.trainer.run_chunk, in_axes=(0, 0, None)))(
        loaded.state, loaded.variants, 1)
    with (out / "metrics.csv").open() as fh:
        written = [r for r in csv.DictReader(fh) if r["chunk"] == "1"]
    assert [int(r["seed"]) for r in written] == loaded.seeds
    np.testing.assert_array_equal(np.asarray(metrics["eval_return"], np.float32),
                                  np.float32([r["eval_return"] for r in written]))
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        run_lib.load_run(tmp_path / "typo")


def test_a_run_that_cannot_learn_is_warned_about():
    """The warning follows each agent's own first learning iteration (no compile needed)."""
    from anstep_jax import run as run_lib
    from anstep_jax.agents import sac

    def warning(make_trainer, config):
        return run_lib.no_learning_warning(make_trainer(config))

    assert "leaves no learner update" in warning(tabular.make_trainer,
                                                 tabular.TabularConfig(**{**SMALL, "learning_starts": 5_000}))
    assert warning(tabular.make_trainer, tabular.TabularConfig(**SMALL)) is None
    # SAC starts learning at ceil(learning_starts / num_envs): 1,999 of 2,000 steps with 4 envs
    # leaves no iteration to learn in; the tabular agent (floor) still learns in its last one
    pendulum = dict(env="Pendulum-v1", steps=2_000, eval_every=1_000, num_envs=4, buffer_size=2_000,
                    learning_starts=1_999)
    assert warning(sac.make_trainer, sac.SACConfig(**pendulum)) is not None
    assert warning(sac.make_trainer, sac.SACConfig(**{**pendulum, "learning_starts": 1_996})) is None
    assert warning(tabular.make_trainer, tabular.TabularConfig(**{**SMALL, "learning_starts": 1_999})) is None


def test_a_cli_run_records_the_command_that_reruns_it(tmp_path):
    """config.json's ``command``: ``anstep`` and the argv, less --out and --overwrite."""
    argv = ["tabular", "--steps", "2000", "--eval-every", "1000", "--seeds", "1", "--out", str(tmp_path / "t"),
            "--overwrite"]
    assert cli.main(argv) == 0
    command = json.loads((tmp_path / "t" / "config.json").read_text())["command"]
    assert command == ["anstep", "tabular", "--steps", "2000", "--eval-every", "1000", "--seeds", "1"]
