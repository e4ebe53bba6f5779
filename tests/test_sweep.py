"""The experiment files under experiments/configs, the sweep runner, collect and make_results."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anstep_jax import plotting
from anstep_jax import run as run_lib
from anstep_jax.config import ConfigError, load_file
from tests.test_run import fake_run

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "experiments" / "configs").glob("*.yaml"))


def load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


sweep, collect, make_results = load("sweep"), load("collect"), load("make_results")


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_every_experiment_file_builds(path, tmp_path):
    """Each committed cell validates (no compile): variants, labels, one program per file."""
    spec = load_file(path)
    agent, _, base, variants, window = sweep.build(spec, {"out": str(tmp_path / "r")})
    assert agent == spec["agent"]
    assert [v.label for v in variants] == [v["label"] for v in spec["variants"]]
    assert window == max(int(v.params.n_max) for v in variants)
    assert base.seeds >= 8, "the paper's comparisons use at least 8 seeds"
    # The comment at the top says how to regenerate this very file.
    assert f"experiments/configs/{path.name}" in path.read_text().split("agent:")[0]


def test_sac_suite_covers_the_issue():
    """Six MJX tasks x {adaptive, n in 1,2,4,8,16, Retrace}, one (n_max, d) for every task."""
    labels, adaptive = {}, set()
    for path in CONFIGS:
        spec = load_file(path)
        if spec["agent"] != "sac":
            continue
        env = spec["config"]["env"]
        if env == "Pendulum-v1":  # the gymnax quick check (sac_pendulum.yaml), not an MJX task
            continue
        if path.stem.endswith(("_decay", "_soft_nstep", "_age_probe", "_soft_vs_plain")):  # studies beside the suite
            continue
        for v in spec["variants"]:
            labels.setdefault(env, set()).add(v["label"])
            if v["target"] == "adaptive":
                adaptive.add((v["n_max"], v["decay"], v.get("decay_unit")))
    want = {"adaptive", "n=1", "n=2", "n=4", "n=8", "n=16", "retrace"}
    assert set(labels) == {"halfcheetah", "hopper", "walker2d", "ant", "swimmer", "humanoid"}
    assert all(v == want for v in labels.values()), labels
    assert len(adaptive) == 1


def test_retrace_and_nstep_in_one_file_is_refused(tmp_path):
    spec = {"agent": "dqn", "config": {"env": "CartPole-v1"},
            "variants": [{"label": "a", "target": "retrace"}, {"label": "b", "target": "nstep"}]}
    with pytest.raises(ConfigError, match="own sweep file"):
        sweep.build(spec, {"out": str(tmp_path)})


def test_retrace_lambda_of_the_variants_is_the_programs(tmp_path):
    """retrace_lambda is compiled into the program: variants that differ in it are refused, and a
    lambda given only in the variants is the one the program runs with (not the config's 1.0)."""
    spec = {"agent": "dqn", "config": {"env": "CartPole-v1"},
            "variants": [{"label": "a", "target": "retrace", "retrace_lambda": 0.9},
                         {"label": "b", "target": "retrace", "retrace_lambda": 0.5}]}
    with pytest.raises(ConfigError, match="different retrace_lambda"):
        sweep.build(spec, {"out": str(tmp_path)})
    spec["variants"][1]["retrace_lambda"] = 0.9
    _, _, base, variants, _ = sweep.build(spec, {"out": str(tmp_path)})
    assert base.target == "retrace" and base.retrace_lambda == 0.9 and len(variants) == 2


def test_non_target_field_in_a_variant_is_refused(tmp_path):
    spec = {"agent": "dqn", "config": {"env": "CartPole-v1"},
            "variants": [{"label": "a", "target": "nstep", "lr": 0.1}]}
    with pytest.raises(ConfigError, match="only target fields"):
        sweep.build(spec, {"out": str(tmp_path)})


def test_bad_sweep_file_exits_2_before_writing(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("agent: dqn\nconfig: {env: NoSuchEnv-v0}\nvariants: [{label: x, target: nstep}]\n")
    assert sweep.main([str(bad), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sweep: error:")
    assert not (tmp_path / "r").exists()


def test_sweep_check_validates_without_running(tmp_path, capsys):
    """``--check``: the file, options and --out checked as a run checks them; nothing is built,
    compiled or written, and what those checks refuse in a run, the check refuses with the same line."""
    cfg = str(ROOT / "experiments" / "configs" / "cartpole.yaml")
    assert sweep.main([cfg, "--out", str(tmp_path / "r"), "--seeds", "3", "--check"]) == 0
    out = capsys.readouterr().out
    assert "valid: dqn, 3 variants x 3 seeds = 9 rows" in out
    assert not (tmp_path / "r").exists()
    assert sweep.main([cfg, "--out", str(tmp_path / "r"), "--only", "nope", "--check"]) == 2
    assert "--only: no variant 'nope'" in capsys.readouterr().err
    # an --out that holds a run is refused, and the run is left alone
    fake_run(tmp_path / "held")
    before = sorted(p.name for p in (tmp_path / "held").iterdir())
    assert sweep.main([cfg, "--out", str(tmp_path / "held"), "--check"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "held").iterdir()) == before


def test_state_too_big_for_the_device_is_refused_before_writing(tmp_path, monkeypatch):
    monkeypatch.setattr(run_lib, "device_memory_bytes", lambda: 1024)
    with pytest.raises(ConfigError, match="GiB per device"):
        fake_run(tmp_path / "r", seeds=64)
    assert not (tmp_path / "r").exists()
    monkeypatch.setattr(run_lib, "device_memory_bytes", lambda: 2**40)
    fake_run(tmp_path / "r", seeds=2)
    assert (tmp_path / "r" / "metrics.csv").exists()


def test_state_bytes_counts_every_row(tmp_path):
    from tests.test_run import FakeConfig, make_fake_trainer

    trainer = make_fake_trainer(FakeConfig(out=str(tmp_path)))
    one = run_lib.state_bytes(trainer, 1)
    # w 4x3 + b 3 + mu 4x3 (float32) + key 2 (uint32) + env_steps + stamp 16 (int32)
    assert one == 4 * (12 + 3 + 12 + 2 + 1 + 16)
    assert run_lib.state_bytes(trainer, 7) == 7 * one


def _write_part(path: Path, variants: dict[str, list[float]], wall: float, first_seed: int = 0) -> None:
    path.mkdir(parents=True)
    with (path / "metrics.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["chunk", "env_steps", "seed", "variant", "eval_return"])
        for v, finals in variants.items():
            for seed, f in enumerate(finals, start=first_seed):
                w.writerow([0, 100, seed, v, f / 2])
                w.writerow([1, 200, seed, v, f])
    (path / "summary.json").write_text(json.dumps({"wall_s": wall, "sps": 1000.0}))
    (path / "config.json").write_text(json.dumps({"versions": {"devices": "TEST GPU"}}))


def test_make_results_merges_the_programs_of_one_task(tmp_path, capsys):
    task = tmp_path / "results" / "sac" / "hopper"
    _write_part(task, {"adaptive": [3.0, 4.0], "n=1": [1.0, 2.0]}, wall=11.0)
    _write_part(task / "retrace", {"retrace": [5.0, 6.0]}, wall=22.0)
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    for row in ("| adaptive | 2 | 200 | 3.50 |", "| n=1 | 2 | 200 | 1.50 |", "| retrace | 2 | 200 | 5.50 |"):
        assert row in text, text
    assert "adaptive, n=1: wall 11 s" in text and "retrace: wall 22 s" in text and "TEST GPU" in text
    assert "| hopper | n=1 | 1.00 |" in text  # P(adaptive > best fixed n): every adaptive seed wins
    (task / "retrace" / "metrics.csv").write_text((task / "metrics.csv").read_text())
    before = doc.read_text()
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 2
    assert "two programs" in capsys.readouterr().err and doc.read_text() == before  # nothing written


def test_make_results_refuses_bad_paths_before_writing_and_links_figures_from_the_doc(tmp_path, capsys):
    """A mistyped --results, --results without --doc (which would rewrite the committed
    docs/results.md), a --doc in a missing folder or naming a folder: one line, exit 2, nothing
    written. A doc elsewhere than the results' parent links the figures relative to itself."""
    results = tmp_path / "mine"
    _write_part(results / "sac" / "hopper", {"adaptive": [3.0, 4.0], "n=1": [1.0, 2.0]}, wall=1.0)
    committed = make_results.DEFAULT_DOC.read_text()
    for argv in (["--results", str(tmp_path / "mnie"), "--doc", str(tmp_path / "d.md")],
                 ["--results", str(results)],
                 ["--results", str(results), "--doc", str(tmp_path / "no" / "d.md")],
                 ["--results", str(results), "--doc", str(tmp_path)]):
        assert make_results.main(argv) == 2, argv
        (err,) = capsys.readouterr().err.strip().splitlines()
        assert err.startswith("make_results: error:"), err
    assert make_results.DEFAULT_DOC.read_text() == committed
    assert not (tmp_path / "d.md").exists() and not (results / "sac" / "hopper.png").exists()
    doc = tmp_path / "report" / "d.md"
    doc.parent.mkdir()
    assert make_results.main(["--results", str(results), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert "![hopper](../mine/sac/hopper.png)" in text, text
    assert (doc.parent / "../mine/sac/hopper.png").is_file()
    assert f"from {results}/*/*/metrics.csv" in text


def test_make_results_pools_the_seeds_of_a_variant_run_as_two_programs(tmp_path, capsys):
    """More seeds of a cell, run later as a program of their own: one row per variant over all
    seeds, each program's wall time named with its seeds; a seed in both programs is refused."""
    task = tmp_path / "results" / "probe" / "seaquest"
    _write_part(task, {"adaptive": [3.0, 4.0], "n=1": [1.0, 2.0]}, wall=11.0)
    later = task / "seeds2"
    _write_part(later, {"adaptive": [5.0, 8.0], "n=1": [0.0, 1.0]}, wall=22.0, first_seed=2)
    rows, finals = make_results.task_table(task)
    assert {r["variant"]: (r["seeds"], r["mean"]) for r in rows} == {"adaptive": (4, 5.0), "n=1": (4, 1.0)}
    assert sorted(finals["adaptive"]) == [3.0, 4.0, 5.0, 8.0]
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    out = doc.read_text()
    assert "| adaptive | 4 | 200 | 5.00 |" in out, out
    assert "adaptive, n=1 (seeds 0, 1): wall 11 s" in out and "adaptive, n=1 (seeds 2, 3): wall 22 s" in out
    (later / "metrics.csv").write_text((task / "metrics.csv").read_text())  # seeds 0, 1 again
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert "seed 0 in two programs" in err and str(task) in err and str(later) in err  # both programs named


def test_make_results_reports_each_adaptive_variant_of_a_grid(tmp_path):
    task = tmp_path / "results" / "grid" / "acrobot"
    _write_part(task, {"adaptive d=0.1": [0.0, 0.5], "adaptive d=1": [3.0, 4.0],
                       "n=1": [1.0, 2.0], "n=3": [0.0, 1.0]}, wall=5.0)
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    # each against the best fixed n (n=1, mean 1.5): d=0.1 loses every pair, d=1 wins every pair
    assert "| acrobot | adaptive d=0.1 | n=1 | 0.00 |" in text, text
    assert "| acrobot | adaptive d=1 | n=1 | 1.00 |" in text, text
    assert "Mean over tasks (95% CI): adaptive d=0.1 0.00 [0.00, 0.00], adaptive d=1 1.00 [1.00, 1.00]" in text


def test_collect_refuses_paths_as_names(tmp_path, capsys):
    run = tmp_path / "run"
    _write_part(run, {"n=1": [1.0]}, wall=1.0)
    assert collect.main([str(run), "..", "x"]) == 2
    assert collect.main([str(run), "sac", "a/b"]) == 2
    assert collect.main([str(tmp_path / "nothing"), "sac", "x"]) == 2


def test_collect_refuses_a_task_that_is_not_the_runs_env_and_a_file_in_the_way(tmp_path, capsys):
    """A misspelt TASK would become a second task of the suite, its seeds counted twice in the
    aggregate: refused unless --any-task-name; a --results that is a file: one line, exit 2."""
    run = tmp_path / "run"
    _write_part(run, {"n=1": [1.0]}, wall=1.0)
    (run / "config.json").write_text(json.dumps({"agent": "dqn", "config": {"env": "CartPole-v1"}}))
    mine = tmp_path / "mine"
    assert collect.main([str(run), "dqn", "CartPol-v1", "--results", str(mine)]) == 2
    assert "is not the run's env 'CartPole-v1'" in capsys.readouterr().err and not mine.exists()
    assert collect.main([str(run), "dqn", "cartpole_long", "--results", str(mine), "--any-task-name"]) == 0
    a_file = tmp_path / "afile"
    a_file.write_text("")
    assert collect.main([str(run), "dqn", "CartPole-v1", "--results", str(a_file)]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert err == f"collect: error: {a_file} is a file, not a directory"


def test_collect_drops_a_previous_runs_summary(tmp_path, monkeypatch, capsys):
    """Re-collecting a run that has no summary.json (killed before writing it) must not leave the
    previous run's summary beside the new metrics."""
    monkeypatch.setattr(collect, "ROOT", tmp_path)
    first, second = tmp_path / "first", tmp_path / "second"
    _write_part(first, {"n=1": [1.0]}, wall=1.0)
    _write_part(second, {"n=1": [2.0]}, wall=2.0)
    (second / "summary.json").unlink()
    assert collect.main([str(first), "sac", "hopper"]) == 0
    assert collect.main([str(second), "sac", "hopper", "--overwrite"]) == 0
    dest = tmp_path / "docs" / "results" / "sac" / "hopper"
    assert not (dest / "summary.json").exists()
    assert (dest / "metrics.csv").read_text() == (second / "metrics.csv").read_text()
    assert "removed" in capsys.readouterr().out


def test_collect_never_replaces_another_run_unasked(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(collect, "ROOT", tmp_path)

    def cell(path, seed, out):
        (path / "config.json").write_text(json.dumps(
            {"agent": "sac", "config": {"env": "hopper", "seed": seed, "out": out}, "variants": [], "window": 4}))

    first, rerun, second = tmp_path / "first", tmp_path / "rerun", tmp_path / "second"
    _write_part(first, {"n=1": [1.0]}, wall=1.0)
    cell(first, 0, "runs/a")
    _write_part(rerun, {"n=1": [1.5]}, wall=1.5)  # the same cell run again (new timing, other --out)
    cell(rerun, 0, "runs/b")
    _write_part(second, {"n=1": [2.0]}, wall=2.0)  # another cell: other seeds
    cell(second, 100, "runs/a")
    dest = tmp_path / "docs" / "results" / "sac" / "hopper"
    assert collect.main([str(first), "sac", "hopper"]) == 0
    assert collect.main([str(first), "sac", "hopper"]) == 0  # the same run again: fine
    assert collect.main([str(second), "sac", "hopper"]) == 2
    assert "already holds a run of another cell" in capsys.readouterr().err
    assert (dest / "metrics.csv").read_text() == (first / "metrics.csv").read_text()
    assert collect.main([str(rerun), "sac", "hopper"]) == 0  # a rerun of the cell replaces it
    assert (dest / "metrics.csv").read_text() == (rerun / "metrics.csv").read_text()
    # --results collects elsewhere, leaving the repository's results alone
    mine = tmp_path / "mine"
    assert collect.main([str(second), "sac", "hopper", "--results", str(mine)]) == 0
    assert (mine / "sac" / "hopper" / "metrics.csv").read_text() == (second / "metrics.csv").read_text()
    assert (dest / "metrics.csv").read_text() == (rerun / "metrics.csv").read_text()


def test_only_selects_variants_and_names_unknown_ones():
    spec = load_file(ROOT / "experiments" / "configs" / "sac_hopper.yaml")
    small = sweep.select_variants(spec, ["n=1", "adaptive"])
    assert [v["label"] for v in small["variants"]] == ["adaptive", "n=1"]
    with pytest.raises(ConfigError, match="no variant 'n=3'"):
        sweep.select_variants(spec, ["n=3"])


def test_set_overrides_config_fields_as_data(tmp_path):
    sets = sweep.parse_sets(["conv_impl=matmul", "lr=1e-3", "seeds=2", "double_dqn=false"])
    assert sets == {"conv_impl": "matmul", "lr": 1e-3, "seeds": 2, "double_dqn": False}
    spec = load_file(ROOT / "experiments" / "configs" / "minatar_breakout.yaml")
    _, _, base, _, _ = sweep.build(spec, {**sweep.parse_sets(["conv_impl=matmul", "seeds=2"]), "out": str(tmp_path)})
    assert base.conv_impl == "matmul" and base.seeds == 2
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        sweep.parse_sets(["conv_impl"])
    with pytest.raises(ConfigError, match="does not parse"):
        sweep.parse_sets(["lr=[1"])


def test_bad_set_exits_2_before_writing(tmp_path, capsys):
    spec = str(ROOT / "experiments" / "configs" / "minatar_breakout.yaml")
    for bad in ("conv_impl=fft", "no_such_field=1", "lr=fast"):
        assert sweep.main([spec, "--out", str(tmp_path / "r"), "--set", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("sweep: error:"), err
    # a field with an option of its own, set both ways (or --out/--resume/--overwrite by --set),
    # would have one of them dropped without a word
    for extra in (["--steps", "5000", "--set", "steps=1000"], ["--seeds", "2", "--set", "seeds=3"],
                  ["--set", f"out={tmp_path / 'other'}"], ["--set", "overwrite=true"]):
        assert sweep.main([spec, "--out", str(tmp_path / "r"), *extra]) == 2, extra
        (err,) = capsys.readouterr().err.strip().splitlines()
        assert err.startswith("sweep: error: --"), err
    assert not (tmp_path / "r").exists() and not (tmp_path / "other").exists()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=40))
def test_iqm_is_the_25_percent_trimmed_mean(values):
    """One IQM for make_results and ``anstep compare`` (they used to disagree, and compare gave
    NaN for 2 seeds): the mean of the middle half, scipy's trim_mean(x, 0.25)."""
    scipy_stats = pytest.importorskip("scipy.stats")
    want = float(scipy_stats.trim_mean(np.asarray(values, np.float64), 0.25))
    assert plotting.iqm(values) == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert make_results.iqm is plotting.iqm


def test_a_yaml_file_that_does_not_parse_names_line_and_column(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("agent: dqn\nconfig: {env: CartPole-v1, steps: 10\nvariants: []\n")
    with pytest.raises(ConfigError, match=r"does not parse: line 3, column 9: expected ',' or '}'"):
        load_file(bad)


def test_the_experiment_file_is_named_as_what_it_is(tmp_path, capsys):
    assert sweep.main([str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err
    assert "the experiment file" in err and "--config" not in err
    assert not (tmp_path / "never").exists()


def test_compare_and_make_results_report_one_auc(tmp_path):
    """`anstep compare` and `make results` read the same run and must print the same area under
    the curve (one definition: the mean over evaluation points and seeds, which a trapezoid over
    steps is not: for evaluations 0, 0, 6 it gives 1.5, the mean gives 2)."""
    from anstep_jax import plotting

    task = tmp_path / "results" / "sac" / "hopper"
    task.mkdir(parents=True)
    with (task / "metrics.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["chunk", "env_steps", "seed", "variant", "eval_return"])
        for seed in range(2):
            for chunk, ret in enumerate((0.0, 0.0, 6.0)):
                w.writerow([chunk, 100 * (chunk + 1), seed, "n=1", ret + seed])
    rows, _ = make_results.task_table(task)
    compare = {r["variant"]: r["auc"] for r in plotting.final_table([task])}
    assert {r["variant"]: r["auc"] for r in rows} == compare == {"n=1": 2.5}


def test_shuffled_age_probe_leaves_age_based_variants_alone():
    """experiments/probe_shuffled_age.py: whole-number and infinite decays get targets.adaptive_n
    exactly; a decay ending in .5 gets about the same mix of n, no longer tied to age."""
    import jax.numpy as jnp

    from anstep_jax import targets

    probe = load("probe_shuffled_age")
    age = jnp.arange(1000, dtype=jnp.int32)
    for decay in (250.0, 1.0, float("inf")):
        np.testing.assert_array_equal(probe.shuffled_or_age_based_n(age, 8, decay),
                                      targets.adaptive_n(age, 8, decay))
    age_based = np.asarray(targets.adaptive_n(age, 8, 250.0))
    shuffled = np.asarray(probe.shuffled_or_age_based_n(age, 8, 250.5))
    assert abs(np.mean(shuffled) - np.mean(age_based)) < 0.1
    assert abs(np.corrcoef(np.asarray(age), shuffled)[0, 1]) < 0.1 < -np.corrcoef(np.asarray(age), age_based)[0, 1]
    reversed_n = np.asarray(probe.shuffled_or_age_based_n(age, 8, 250.25))  # 4 d = 1001 > every age
    assert abs(np.mean(reversed_n) - np.mean(age_based)) < 0.1
    assert np.all(np.diff(reversed_n) >= 0) and reversed_n[0] == 1 and reversed_n[-1] == 8
    assert targets.adaptive_n is probe._age_based  # loading the probe patches nothing


def test_probe_files_run_only_through_their_probe(tmp_path, capsys):
    """A file marked ``probe: shuffled_age`` is refused by sweep.py (its probe variants would train as
    plain age-based ones) with a line naming the probe's script, before anything is written; the
    probe refuses a plain file; and make_results' rerun command for a probe run names the probe."""
    probe_file = ROOT / "experiments" / "configs" / "cartpole_shuffled_age.yaml"
    plain_file = ROOT / "experiments" / "configs" / "cartpole.yaml"
    assert sweep.main([str(probe_file), "--out", str(tmp_path / "a"), "--check"]) == 2
    err = capsys.readouterr().err
    assert "python experiments/probe_shuffled_age.py" in err and len(err.strip().splitlines()) == 1
    import sys

    probe = load("probe_shuffled_age")
    try:
        assert probe.main([str(plain_file), "--out", str(tmp_path / "b"), "--check"]) == 2
        assert "plain experiment" in capsys.readouterr().err
        assert probe.main([str(probe_file), "--out", str(tmp_path / "c"), "--check"]) == 0
    finally:
        from anstep_jax import targets

        targets.adaptive_n = probe._age_based
        if "sweep" in sys.modules:  # the module the probe script drives
            sys.modules["sweep"].ACTIVE_PROBE = None
    assert not any((tmp_path / d).exists() for d in "abc")
    assert sweep.runner_for(load_file(probe_file)) == "experiments/probe_shuffled_age.py"
    assert sweep.runner_for(load_file(plain_file)) == "experiments/sweep.py"
    with pytest.raises(ConfigError, match="probe must be one of"):
        sweep.runner_for({"probe": "shuffle"})
    record = json.loads((ROOT / "docs" / "results" / "dqn_cartpole_shuffled_age" / "CartPole-v1" / "config.json").read_text())
    assert not record.get("command")  # a run from before commands were recorded: matched to its file
    assert make_results.matched_command(record)[:2] == ["python", "experiments/probe_shuffled_age.py"]


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_probe_marker_decays_only_in_probe_files(path, tmp_path):
    """A file is marked ``probe: shuffled_age`` exactly when one of its variants' decays, in
    updates and float32 as the probe reads it, ends in .25, .5 or .75 (a probe mode), and its
    header names the script that runs it: a marker decay outside a probe file would train
    silently as a plain age-based variant, and one that float32 or a unit conversion rounds away
    would silently drop the probe."""
    spec = load_file(path)
    variants = sweep.build(spec, {"out": str(tmp_path / "r")})[3]
    marked = []
    for v, raw in zip(variants, spec.get("variants") or [{}], strict=True):
        d = float(np.float32(v.params.decay))
        if np.isfinite(d) and d % 1 in (0.25, 0.5, 0.75):
            marked.append(v.label)
        if spec.get("probe") and raw.get("decay") is not None and float(raw["decay"]) % 1:
            assert raw.get("decay_unit") == "updates" and d == float(raw["decay"]), (path.name, raw, d)
    assert (spec.get("probe") == "shuffled_age") == bool(marked), (path.name, marked)
    assert f"python {sweep.runner_for(spec)} experiments/configs/{path.name}" in path.read_text().split("agent:")[0]


def test_sweep_all_runs_each_file_through_its_own_script(tmp_path):
    sweep_all = load("sweep_all")
    configs = ROOT / "experiments" / "configs"
    entries = sweep_all.plan([str(configs / "cartpole_rolled_age.yaml"), str(configs / "cartpole.yaml")],
                             str(tmp_path), None, None, [], False, False)
    assert [Path(argv[0]).relative_to(ROOT).as_posix() for _, _, argv in entries] == [
        "experiments/probe_shuffled_age.py", "experiments/sweep.py"]


def test_rolled_age_probe_keeps_the_batch_mix_of_n_exactly_and_drops_the_link():
    """A decay ending in .75: each sample takes the age of the sample half a batch away, so the
    batch's multiset of n is the age-based one (whatever the ages, a replay that never wraps
    included), the sample's own age no longer sets its n, and under vmap (a row per variant) the
    roll stays inside each row's batch."""
    import jax
    import jax.numpy as jnp

    from anstep_jax import targets

    probe = load("probe_shuffled_age")
    rng = np.random.default_rng(0)
    age = jnp.asarray(rng.integers(0, 20_000, size=(3, 1024)), jnp.int32)  # 3 rows of a batch
    decay = jnp.asarray([6250.75, 6250.0, 100000.75], jnp.float32)
    got = np.asarray(jax.vmap(probe.shuffled_or_age_based_n, in_axes=(0, None, 0))(age, 32, decay))
    # the age-based n at the same d (the .75 is part of d: the mix is exactly that d's)
    whole = np.asarray(jax.vmap(targets.adaptive_n, in_axes=(0, None, 0))(age, 32, decay))
    np.testing.assert_array_equal(got[1], whole[1])  # a whole-number d: age-based, untouched
    for row in (0, 2):
        np.testing.assert_array_equal(np.sort(got[row]), np.sort(whole[row]))  # the same mix of n
        np.testing.assert_array_equal(got[row], np.roll(whole[row], 512))  # taken from a partner
        assert abs(np.corrcoef(np.asarray(age[row]), got[row])[0, 1]) < 0.1
        assert np.corrcoef(np.asarray(age[row]), whole[row])[0, 1] < -0.5


def _paired_reference(ref, other):
    """Plain-Python reference for plotting.paired_differences: per common seed, the mean over the
    evaluation points both variants have on every common seed, and the last of them."""
    seeds = sorted(set(ref) & set(other))
    steps = sorted(set.intersection(*[set(c[s]) for c in (ref, other) for s in seeds]))
    out = {}
    for name in ("auc", "final"):
        diffs = []
        for s in seeds:
            a = [ref[s][t] for t in steps]
            b = [other[s][t] for t in steps]
            diffs.append(sum(a) / len(a) - sum(b) / len(b) if name == "auc" else a[-1] - b[-1])
        mean = sum(diffs) / len(diffs)
        var = sum((d - mean) ** 2 for d in diffs) / (len(diffs) - 1)
        out[name] = (mean, (var / len(diffs)) ** 0.5, sum(d > 0 for d in diffs))
    return len(seeds), steps[-1], out


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_paired_differences_match_a_plain_reference(data):
    """Random seed sets that overlap in part, and a seed of one variant missing an evaluation
    point: only common seeds and common points enter, as the plain reference computes them."""
    values = st.floats(-1e3, 1e3, allow_nan=False, width=32)
    steps = [100, 200, 300]

    def variant():
        seeds = data.draw(st.sets(st.integers(0, 5), min_size=2, max_size=6))
        return {s: {t: data.draw(values) for t in steps} for s in seeds}

    ref, other = variant(), variant()
    if data.draw(st.booleans()):  # one of ref's seeds lacks the middle evaluation
        del ref[min(ref)][200]
    curves = {"adaptive": ref, "n=1": other}
    rows = plotting.paired_differences(curves, "adaptive")
    if len(set(ref) & set(other)) < 2:
        assert rows == []
        return
    seeds, last, want = _paired_reference(ref, other)
    (row,) = rows
    assert (row["variant"], row["seeds"], row["env_steps"]) == ("n=1", seeds, last)
    for name, (mean, se, wins) in want.items():
        assert row[name] == pytest.approx(mean, rel=1e-9, abs=1e-6)
        assert row[f"{name}_se"] == pytest.approx(se, rel=1e-9, abs=1e-6)
        assert row[f"{name}_wins"] == wins


def test_paired_differences_name_a_missing_reference():
    with pytest.raises(ValueError, match="no variant 'adaptive' .*n=1, n=3"):
        plotting.paired_differences({"n=1": {0: {1: 0.0}}, "n=3": {0: {1: 0.0}}}, "adaptive")


def test_make_results_prints_adaptive_minus_each_variant_by_seed(tmp_path):
    """Seed 0: adaptive 3 vs n=1 1 (curves 1.5, 3 and 0.5, 1), seed 1: 4 vs 2 (2, 4 and 1, 2):
    final differences 2, 2 (SE 0), AUC differences 1.5, 1.5."""
    task = tmp_path / "results" / "probe" / "seaquest"
    _write_part(task, {"adaptive": [3.0, 4.0], "n=1": [1.0, 2.0]}, wall=11.0)
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert "| adaptive minus | seeds | AUC difference | ahead | final difference | ahead |" in text, text
    assert "| n=1 | 2 | +1.50 +- 0.00 | 2/2 | +2.00 +- 0.00 | 2/2 |" in text, text
    grid = tmp_path / "results" / "grid" / "acrobot"  # no variant named adaptive: no paired table
    _write_part(grid, {"adaptive d=1": [3.0, 4.0], "n=1": [1.0, 2.0]}, wall=5.0)
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    assert doc.read_text().count("| adaptive minus |") == 1


def test_stratified_bootstrap_with_one_task_is_the_plain_bootstrap():
    x = np.random.default_rng(3).normal(size=8)
    lo, hi = plotting.stratified_bootstrap_ci([(x,)], lambda gs: float(gs[0][0].mean()), seed=5)
    want_lo, want_hi = plotting.bootstrap_ci(x[:, None], seed=5)
    assert (lo, hi) == pytest.approx((float(want_lo[0]), float(want_hi[0])), rel=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=6), min_size=1, max_size=4))
def test_stratified_bootstrap_never_moves_seeds_between_tasks(tasks):
    """Each task a constant (its first value): a resample inside each task leaves every task's mean
    as it is, so the mean over tasks has a zero-width interval. Pooling the seeds of all tasks
    before resampling (no strata) would not."""
    groups = [(np.full(len(t), t[0]),) for t in tasks]
    lo, hi = plotting.stratified_bootstrap_ci(groups, lambda gs: float(np.mean([g[0].mean() for g in gs])), reps=50)
    want = float(np.mean([t[0] for t in tasks]))
    assert lo == pytest.approx(want, abs=1e-9) and hi == pytest.approx(want, abs=1e-9)


def test_make_results_aggregate_has_stratified_intervals(tmp_path):
    """Two tasks; on each, adaptive's seeds all beat n=1's, so P(adaptive > n=1) is 1 in every
    resample and its interval is [1, 1]; the IQM intervals bracket the point IQM."""
    for task in ("hopper", "walker"):
        _write_part(tmp_path / "results" / "sac" / task, {"adaptive": [3.0, 4.0, 5.0], "n=1": [0.0, 1.0, 2.0]}, wall=1.0)
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert "Mean over tasks (95% CI): 1.00 [1.00, 1.00]" in text, text
    rows = [line for line in text.splitlines() if line.startswith("| adaptive | ") and line.count("|") == 5]
    (row,) = rows
    tasks, point, interval = row.split("|")[2:5]
    assert int(tasks) == 2
    lo, hi = map(float, interval.strip(" []").split(","))
    assert lo <= float(point) <= hi and lo < hi


def test_make_results_reports_adaptive_against_each_variant_over_tasks(tmp_path):
    """Beside the best fixed n (picked after the fact), P(adaptive > each other variant) averaged
    over the tasks that have both: adaptive beats n=1 everywhere (1.00), loses to n=2 on hopper and
    beats it on walker (0.50), and Retrace, run on hopper only, counts one task. With a single other
    variant the table would repeat the best-fixed-n rows, so it is left out."""
    sac = tmp_path / "results" / "sac"
    _write_part(sac / "hopper", {"adaptive": [3.0, 4.0, 5.0], "n=1": [0.0, 1.0, 2.0], "n=2": [6.0, 7.0, 8.0]}, wall=1.0)
    _write_part(sac / "hopper" / "retrace", {"retrace": [4.5, 4.5, 4.5]}, wall=1.0)
    _write_part(sac / "walker", {"adaptive": [3.0, 4.0, 5.0], "n=1": [0.0, 1.0, 2.0], "n=2": [0.0, 0.5, 1.0]}, wall=1.0)
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    table = doc.read_text().split("P(adaptive > each other variant)", 1)[1]
    assert "| n=1 | 2 | 1.00 | [1.00, 1.00] |" in table, table
    assert "| n=2 | 2 | 0.50 | [0.50, 0.50] |" in table
    assert "| retrace | 1 | 0.33 | [" in table  # one task: adaptive's 3, 4, 5 against 4.5

    only = tmp_path / "only"
    for task in ("hopper", "walker"):
        _write_part(only / "sac" / task, {"adaptive": [3.0, 4.0], "n=1": [0.0, 1.0]}, wall=1.0)
    assert make_results.main(["--results", str(only), "--doc", str(tmp_path / "only.md")]) == 0
    assert "each other variant" not in (tmp_path / "only.md").read_text()


def test_make_results_aggregates_tasks_of_different_budgets_at_a_common_step(tmp_path):
    """hopper ran to 200 steps, walker to 300: the first aggregate takes each at its own budget
    (adaptive ahead on both: P = 1), the second both at 200, where walker's adaptive was behind
    (P = 0 there), so the mean is 0.5; and the budgets are named."""
    _write_part(tmp_path / "results" / "sac" / "hopper", {"adaptive": [3.0, 4.0], "n=1": [0.0, 1.0]}, wall=1.0)
    walker = tmp_path / "results" / "sac" / "walker"
    walker.mkdir(parents=True)
    with (walker / "metrics.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["chunk", "env_steps", "seed", "variant", "eval_return"])
        for v, (at200, at300) in {"adaptive": (0.0, 9.0), "n=1": (5.0, 1.0)}.items():
            for seed in (0, 1):
                w.writerows([[0, 100, seed, v, 0.0], [1, 200, seed, v, at200 + seed * 0.1],
                             [2, 300, seed, v, at300 + seed * 0.1]])
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(tmp_path / "results"), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert "different budgets (hopper 200, walker 300 env steps)" in text, text
    own, common = text.split("**Aggregate at 200 env steps")
    assert "Mean over tasks (95% CI): 1.00 [1.00, 1.00]" in own
    assert "Mean over tasks (95% CI): 0.50 [0.50, 0.50]" in common
    assert "| walker | n=1 | 0.00 |" in common and "| walker | n=1 | 1.00 |" in own


def test_sweep_nonfinite_is_one_line_and_exit_3(tmp_path, capsys):
    """A run whose loss blows up (lr 1e30) stops as runs.md's exit-code table says: one line on
    stderr, exit 3, summary.json ``status: nonfinite`` (not a traceback)."""
    out = tmp_path / "nan"
    rc = sweep.main([str(ROOT / "experiments" / "configs" / "cartpole.yaml"), "--out", str(out),
                     "--steps", "4000", "--seeds", "1", "--only", "n=1", "--set", "eval_every=2000",
                     "--set", "learning_starts=500", "--set", "buffer_size=2000", "--set", "lr=1e30",
                     "--set", "max_grad_norm=0", "--set", "checkpoint_every=0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3
    assert len(err) == 1 and err[0].startswith("sweep: error: non-finite")
    assert json.loads((out / "summary.json").read_text())["status"] == "nonfinite"


def test_rerun_command_drops_where_a_run_goes_and_keeps_what_it_is():
    argv = ["experiments/configs/sac_ant.yaml", "--out", "runs/x", "--set", "steps=256000", "--resume",
            "--only", "n=1,n=2", "--out=runs/y", "--overwrite"]
    assert run_lib.rerun_command(["python", "experiments/sweep.py"], argv) == [
        "python", "experiments/sweep.py", "experiments/configs/sac_ant.yaml", "--set", "steps=256000",
        "--only", "n=1,n=2"]


def test_a_sweep_records_the_command_that_reruns_it_and_make_results_prints_it(tmp_path):
    """config.json's ``command`` is the sweep's own command line without --out/--resume; it passes
    ``sweep.py --check`` as written, and make_results prints it under the task's table."""
    cfg = "experiments/configs/cartpole.yaml"
    args = ["--steps", "2000", "--seeds", "1", "--only", "n=1", "--set", "eval_every=1000",
            "--set", "learning_starts=500", "--set", "buffer_size=1000", "--set", "checkpoint_every=0"]
    out = tmp_path / "runs" / "cp"
    assert sweep.main([cfg, "--out", str(out), *args]) == 0
    command = json.loads((out / "config.json").read_text())["command"]
    assert command == ["python", "experiments/sweep.py", cfg, *args]
    assert sweep.main([*command[2:], "--out", str(tmp_path / "again"), "--check"]) == 0
    results = tmp_path / "results"
    assert collect.main([str(out), "dqn", "CartPole-v1", "--results", str(results)]) == 0
    doc = tmp_path / "results.md"
    assert make_results.main(["--results", str(results), "--doc", str(doc)]) == 0
    assert f"Rerun it: `python experiments/sweep.py {cfg} --steps 2000 --seeds 1 --only n=1 --set eval_every=1000" in doc.read_text()


def test_make_results_finds_the_command_of_a_run_that_did_not_record_one():
    """An older run's config.json (no ``command``): make_results names the experiments file and
    the --only/--set options that rebuild its config, variants and window, and nothing for a run
    that no file rebuilds (a field no option reproduces)."""
    spec = load_file(ROOT / "experiments" / "configs" / "acrobot.yaml")
    spec = sweep.select_variants(spec, ["adaptive", "n=1"])
    _, _, base, variants, window = sweep.build(spec, {"out": "-", "steps": 123456, "seed": 9})
    record = dict(agent="dqn", config={**base.to_dict(), "out": "runs/old"}, window=window,
                  variants=run_lib.variant_records(variants))
    assert make_results.matched_command(record) == [
        "python", "experiments/sweep.py", "experiments/configs/acrobot.yaml", "--only", "adaptive,n=1",
        "--set", "seed=9", "--set", "steps=123456"]
    assert make_results.matched_command({**record, "window": window + 1}) is None
    renamed = [dict(v, label="other") if v["label"] == "n=1" else v for v in record["variants"]]
    assert make_results.matched_command({**record, "variants": renamed}) is None


def test_soft_and_plain_sac_rows_share_one_program_and_match_their_own_programs(tmp_path):
    """``soft_nstep`` may vary across a file's variants: the rows run in one program with the flag
    as per-row data (TargetParams.soft_nstep), each row the same, bit for bit on the CPU, as in a
    program of its own kind, and config.json records each row's flag (so a rerun rebuilds it)."""
    cfg = dict(env="Pendulum-v1", num_envs=2, buffer_size=64, batch_size=8, hidden=16,
               updates_per_iter=1, learning_starts=0, steps=40, eval_every=20, eval_episodes=1,
               seeds=2, checkpoint_every=0)
    plain = {"label": "n=4", "target": "nstep", "n": 4}
    soft = {"label": "n=4 soft", "target": "nstep", "n": 4, "soft_nstep": True}

    def run(name, variants):
        spec = tmp_path / f"{name}.yaml"
        spec.write_text(json.dumps({"agent": "sac", "config": cfg, "variants": variants}))
        assert sweep.main([str(spec), "--out", str(tmp_path / name)]) == 0
        with open(tmp_path / name / "metrics.csv") as f:
            return {(r["variant"], r["seed"], r["env_steps"]): (r["eval_return"], r["loss"], r["q_mean"])
                    for r in csv.DictReader(f)}

    mixed = run("mixed", [plain, soft])
    alone = {**run("plain", [plain]), **run("soft", [soft])}
    assert mixed.keys() == alone.keys()
    got, want = (np.array([d[k] for k in sorted(alone)], float) for d in (mixed, alone))
    # Equal up to float rounding: XLA may order a reduction differently in a program of 4 rows
    # than in one of 2 (seen: 1 metric of 24 off in its 8th digit).
    np.testing.assert_allclose(got, want, rtol=1e-6)
    q_mean = {k[0]: float(v[2]) for k, v in mixed.items() if k[2] == "40" and k[1] == "0"}
    assert abs(q_mean["n=4"] - q_mean["n=4 soft"]) > 1e-4 * abs(q_mean["n=4"])  # the flag acts on its rows
    record = json.loads((tmp_path / "mixed" / "config.json").read_text())
    assert [v.get("soft_nstep") for v in record["variants"]] == [False, True]
    assert record["config"]["soft_nstep"] is True
    plain_record = json.loads((tmp_path / "plain" / "config.json").read_text())
    assert "soft_nstep" not in plain_record["variants"][0]  # one kind of row: the config's, as before
    loaded = run_lib.load_run(tmp_path / "mixed")
    assert np.asarray(loaded.variants.soft_nstep).tolist() == [0.0, 0.0, 1.0, 1.0]  # rows: variant-major
