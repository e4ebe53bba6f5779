"""Each figure command runs in its --quick setting and writes a sane PNG + CSV (+ summary)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

try:
    from tests.scripts import load_script
except ImportError:  # run from inside tests/
    from scripts import load_script


ACROBOT = str(Path(__file__).resolve().parents[1] / "experiments" / "configs" / "acrobot.yaml")


def load(name):
    return load_script("experiments", name)


def read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def finite(rows, cols):
    for r in rows:
        for c in cols:
            assert math.isfinite(float(r[c])), (c, r)


CASES = {
    "fig1_error_decomposition": (
        ["fig1_error_decomposition.csv"],
        ["age", "n", "total", "offpolicy", "approx", "residual", "total_se"],
    ),
    "fig2_policy_age": (["fig2_policy_age.csv"], ["age", "abs_log_ratio", "fit"]),
    "fig3_nstar_fit": (["fig3_nstar_fit.csv"], ["age", "n_star", "error_at_n_star"]),
    "tpe_search": (["tpe_search.csv"], ["n_max", "d", "objective", "final_return", "auc"]),
}


# SAC (`--agent sac|both`) is not run here: with it this file plus test_analysis.py took 4.6 min
# on 2 CPU cores.  tests/test_analysis.py covers the SAC path on a tiny setting; the --quick SAC
# figures are run by hand (docs/analysis.md).  Add ("fig1_error_decomposition", "sac") to run it.
RUNS = [(name, "tabular") for name in CASES]


@pytest.mark.slow
@pytest.mark.parametrize("name,agent", RUNS, ids=[f"{n}-{a}" for n, a in RUNS])
def test_quick(name, agent, tmp_path):
    mod = load(name)
    argv = ["--quick", "--out", str(tmp_path)]
    if name != "tpe_search":
        argv += ["--agent", agent]
    if name == "tpe_search":
        argv += ["--trials", "2", "--trials-per-batch", "2", "--seeds", "1"]
    summary = mod.main(argv)
    csvs, cols = CASES[name]
    for c in csvs:
        rows = read(tmp_path / c)
        assert rows, c
        assert set(cols) <= set(rows[0]), (cols, rows[0].keys())
        finite(rows, cols)
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(p.stat().st_size > 1000 for p in pngs)
    assert list(tmp_path.glob("*summary.json"))
    json.dumps(summary)
    if name == "fig1_error_decomposition":
        rows = read(tmp_path / csvs[0])
        assert {r["agent"] for r in rows} == {agent}
        for r in rows:  # the decomposition identity, bucket by bucket
            s = float(r["offpolicy"]) + float(r["approx"]) + float(r["residual"])
            assert abs(float(r["total"]) - s) < 1e-3
    if name == "fig3_nstar_fit":
        assert all(1 <= int(r["n_star"]) <= 64 for r in read(tmp_path / csvs[0]))
    if name == "tpe_search":
        assert summary["total_trials"] >= 2
        # Resuming the same storage adds to the study instead of starting over.
        again = mod.main(argv)
        assert [c["trials_this_call"] for c in again["calls"]] == [2, 2]  # earlier calls kept
        assert again["total_trials"] >= summary["total_trials"] + 2
        assert len(read(tmp_path / "tpe_search.csv")) == again["total_trials"]  # appended
        held = read(tmp_path / "tpe_compare.csv")  # the best (n_max, d) against n = 1 and 4
        assert [r["variant"] for r in held][1:] == ["n=1", "n=4"]
        assert held[0]["variant"].startswith("adaptive n_max=")
        finite(held, ["objective", "final_return", "auc", "adaptive_wins"])


def test_tpe_bad_compare_fixed_writes_nothing(tmp_path):
    mod = load("tpe_search")
    for bad in ("1,x", "0,4", "99"):
        with pytest.raises(SystemExit):
            mod.main(["--quick", "--out", str(tmp_path / "never"), "--compare-fixed", bad])
    assert not (tmp_path / "never").exists()


@pytest.mark.slow
def test_tpe_on_an_experiment_files_task(tmp_path):
    """--config takes the task (agent, env, budget) from an experiment file, --set shrinks it and
    --n-max-range bounds the search: the trials and the summary say so."""
    mod = load("tpe_search")
    summary = mod.main(["--config", ACROBOT, "--out", str(tmp_path),
                        "--set", "steps=2000", "--set", "eval_every=1000", "--set", "learning_starts=200",
                        "--set", "buffer_size=1000", "--set", "eval_episodes=1", "--trials", "2",
                        "--trials-per-batch", "2", "--seeds", "1", "--compare-fixed", "1",
                        "--n-max-range", "2,3", "--d-range", "0.1,0.2"])
    assert (summary["agent"], summary["env"], summary["steps"]) == ("dqn", "Acrobot-v1", 2000)
    trials = read(tmp_path / "tpe_search.csv")
    assert len(trials) == 2
    assert all(2 <= int(r["n_max"]) <= 3 and 0.1 <= float(r["d"]) <= 0.2 for r in trials), trials
    assert [r["variant"] for r in read(tmp_path / "tpe_compare.csv")][1:] == ["n=1"]


@pytest.mark.parametrize("argv,needle", [
    (["--set", "steps=-1"], "--steps must be >= 1"),
    (["--agent", "sac"], "is for agent 'dqn'"),
    (["--set", "nope=1"], "unknown config field 'nope'"),
    (["--n-max-range", "4,2"], "--n-max-range needs 1 <= LOW <= HIGH"),
    (["--quick"], "--quick and --config"),
])
def test_tpe_config_file_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, argv, needle):
    mod = load("tpe_search")
    with pytest.raises(SystemExit) as stopped:
        mod.main(["--config", ACROBOT, "--out", str(tmp_path / "never"), *argv])
    assert stopped.value.code == 2
    assert needle in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("script,argv,needle", [
    ("fig1_error_decomposition", ["--quick", "--steps", "0"], "--steps must be >= 1"),
    ("fig3_nstar_fit", ["--quick", "--agent", "sac", "--steps", "-5"], "--steps must be >= 1"),
    ("sac_pendulum", ["--decay", "0"], "--decay must be > 0"),
    ("sac_pendulum", ["--target", "foo"], "--target must be one of"),
])
def test_experiment_scripts_refuse_bad_input_in_one_line(tmp_path, capsys, script, argv, needle):
    mod = load(script)
    with pytest.raises(SystemExit) as stopped:
        mod.main(argv + (["--out", str(tmp_path / "never")] if script.startswith("fig") else []))
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and "Traceback" not in "\n".join(err)
    assert not (tmp_path / "never").exists()


def test_figure_scripts_keep_earlier_results_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "fig2"
    out.mkdir()
    (out / "fig2_summary.json").write_text('{"earlier": true}')
    with pytest.raises(SystemExit) as stopped:
        load("fig2_policy_age").main(["--quick", "--out", str(out)])
    assert stopped.value.code == 2
    assert "pass --overwrite to replace them" in capsys.readouterr().err
    assert (out / "fig2_summary.json").read_text() == '{"earlier": true}'
    assert sorted(p.name for p in out.iterdir()) == ["fig2_summary.json"]


def test_tpe_default_d_range_is_in_buffer_spans_whatever_the_configs_unit():
    """SAC counts d in learner updates by default; the search's default d range (0.01-2) is in
    buffer spans, so such a config is searched in buffer spans, and said so."""
    from anstep_jax import tune
    from anstep_jax.agents import sac

    config, note = tune.searched_in_buffer_spans(sac.SACConfig())
    assert config.decay_unit == "buffer" and "--d-range" in note
    assert tune.decay_to_updates(config, 0.5) > 1000  # half a buffer span, not half an update
    same, none = tune.searched_in_buffer_spans(config)
    assert same is config and none is None
