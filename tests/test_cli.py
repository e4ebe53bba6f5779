"""The ``anstep`` command: help lists every flag with its default, bad input exits 2 in one line,
``plot``/``compare`` work on run directories.

Runs are made with the fake agent of tests/test_run.py (same Trainer protocol, compiles in about a
second), so this module compiles no real agent.
"""

from __future__ import annotations

import csv
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from anstep_jax import cli
from anstep_jax import run as run_lib

try:
    from tests import test_run as fake
except ImportError:  # pragma: no cover - tests/ on sys.path
    import test_run as fake

PY = sys.executable


def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _exit_code(fn) -> int:
    try:
        return fn()
    except SystemExit as e:
        return e.code


def test_top_level_help_lists_commands_without_importing_agents():
    code = ("import sys; from anstep_jax import cli\n"
            "try:\n    cli.main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "heavy = [m for m in sys.modules if m.startswith('anstep_jax.agents.') or m in "
            "('brax', 'mujoco', 'gymnax', 'optax', 'orbax.checkpoint', 'matplotlib')]\n"
            "assert not heavy, heavy\n")
    out = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for name in ("dqn", "sac", "tabular", "demo", "plot", "compare"):
        assert f"    {name}" in out.stdout
    assert "exit codes" in out.stdout
    assert "warp" not in out.stdout + out.stderr


@pytest.mark.parametrize("agent", list(cli.AGENTS))
def test_agent_help_lists_every_field_and_default(capsys, agent):
    module, cls_name, _ = cli.AGENTS[agent]
    cls = getattr(cli.import_agent(agent), cls_name)  # every agent must import in the test env
    text = " ".join(_help(capsys, agent).split())  # unwrap argparse's line breaks
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        assert flag in text, flag
        assert f"(default: {f.default!r})" in text, (flag, f.default)
    assert "warp" not in text


def test_sac_help_has_no_warp_noise():
    out = subprocess.run([sys.executable, "-m", "anstep_jax.cli", "sac", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "--env" in out.stdout and "(default:" in out.stdout
    assert "Failed to import" not in out.stdout + out.stderr


@pytest.mark.parametrize("argv,needle", [
    (["dqn", "--stepz", "10", "--out", "x"], "unrecognized arguments: --stepz"),
    (["dqn", "--step", "10", "--out", "x"], "unrecognized arguments: --step"),  # no abbreviations
    (["nope"], "invalid choice: 'nope'"),
    (["dqn", "--lr", "abc", "--out", "x"], "--lr: not a number"),
    (["dqn", "--steps", "1.5", "--out", "x"], "--steps: not an integer"),
    (["dqn", "--target", "bogus", "--out", "x"], "invalid choice: 'bogus'"),
    (["dqn", "--steps", "0", "--out", "x"], "--steps must be >= 1"),
    (["dqn", "--seeds", "-1", "--out", "x"], "--seeds must be >= 1"),
    (["dqn", "--gamma", "1.5", "--out", "x"], "--gamma must be in (0, 1]"),
    (["dqn", "--env", "NoSuchEnv-v0", "--out", "x"], "unknown env 'NoSuchEnv-v0'"),
    (["dqn", "--env", "Pendulum-v1", "--out", "x"], "continuous actions"),
    (["dqn", "--eval-every", "3", "--out", "x"], "--eval-every (3) must be >= --num-envs"),
    (["dqn", "--batch-size", "100000", "--out", "x"], "exceeds --buffer-size"),
    (["dqn", "--resume", "--overwrite", "--out", "x"], "exclude each other"),
    (["sac", "--reset-every", "-1", "--out", "x"], "--reset-every must be >= 0"),
    (["dqn"], "--out DIR is required"),
    (["plot", "no/such/run"], "not a run directory"),
    (["compare", "no/such/run"], "not a run directory"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert _exit_code(lambda: cli.main(argv)) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1, err
    assert needle in err, err
    assert err.startswith("anstep")
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_bad_flag_in_subprocess_is_one_line(tmp_path):
    out = subprocess.run([str(Path(PY).with_name("anstep")), "dqn", "--no-such-flag"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip() == "anstep: error: unrecognized arguments: --no-such-flag"
    assert out.stdout == ""


# ---------------------------------------------------------------------------- plot and compare
@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    a, b = base / "run_a", base / "run_b"
    run_lib.run("fake", fake.FakeConfig(out=str(a), seeds=3, progress=False), fake.make_fake_trainer)
    run_lib.run("fake", fake.FakeConfig(out=str(b), seeds=3, lr=0.2, target="nstep", n=2,
                                        progress=False), fake.make_fake_trainer)
    return a, b


def test_plot_two_runs(two_runs, tmp_path, capsys):
    png = tmp_path / "both.png"
    assert cli.main(["plot", *map(str, two_runs), "--png", str(png), "--title", "two"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(png) in capsys.readouterr().out
    for run in two_runs:
        assert (run / "curve.png").stat().st_size > 1000


def test_plot_refuses_an_output_that_is_not_a_png_file(two_runs, tmp_path, capsys):
    """``--png notes.md`` (matplotlib would raise on the format) and ``--png <a run folder>``
    (matplotlib would write ``<folder>.png`` beside it): one line, exit 2, nothing written."""
    (tmp_path / "notes.md").write_text("mine")
    for png in (tmp_path / "notes.md", two_runs[0]):
        assert cli.main(["plot", *map(str, two_runs), "--png", str(png)]) == 2
        (err,) = capsys.readouterr().err.strip().splitlines()
        assert "name a .png file" in err, err
    assert (tmp_path / "notes.md").read_text() == "mine" and not Path(f"{two_runs[0]}.png").exists()


def test_plot_a_training_metric(two_runs, tmp_path, capsys):
    """``--metric`` plots any per-chunk column (here the effective n) at the chunks' env steps;
    a column a run has no values of is one line, before any file is written."""
    import csv

    from anstep_jax import plotting

    curves = plotting.read_curves(two_runs[1], "mean_n_effective")
    with (two_runs[1] / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["variant"], int(r["seed"]), int(r["env_steps"])): float(r["mean_n_effective"]) for r in rows} == {
        (v, seed, t): x for v, seeds in curves.items() for seed, c in seeds.items() for t, x in c.items()}
    png = tmp_path / "n.png"
    assert cli.main(["plot", *map(str, two_runs), "--metric", "mean_n_effective", "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()
    assert cli.main(["plot", str(two_runs[0]), "--metric", "variant", "--png", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--metric variant" in err[0] and "mean_n_effective" in err[0]
    # a run older than a column: blank cells are left out, and a column with none is refused
    old = tmp_path / "old"
    old.mkdir()
    header = list(rows[0])
    with (old / "metrics.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, header)
        w.writeheader()
        w.writerows({**r, "mean_trace_reach": ""} for r in rows)
    assert plotting.read_curves(old, "mean_trace_reach") == {}
    assert cli.main(["plot", str(old), "--metric", "mean_trace_reach", "--png", str(tmp_path / "y.png")]) == 2
    assert "has no values of it" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "y.png").exists()


def test_compare_two_runs(two_runs, capsys):
    assert cli.main(["compare", *map(str, two_runs)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].startswith("| run | variant | seeds |")
    body = out[2:]
    assert len(body) == 2
    assert body[0].startswith("| run_a | adaptive(") and "| 3 | 60 |" in body[0]
    assert body[1].startswith("| run_b | n=2 |")


def test_compare_paired_subtracts_seed_by_seed(two_runs, capsys):
    """run_a's variant minus run_b's, pooled over the two runs: the same numbers as
    plotting.paired_differences on the merged curves; an unknown variant is one line."""
    from anstep_jax import plotting

    curves = plotting.merge_curves(two_runs)
    ref = next(v for v in curves if v.startswith("adaptive"))
    assert cli.main(["compare", *map(str, two_runs), "--paired", ref]) == 0
    out = capsys.readouterr().out
    (row,) = plotting.paired_differences(curves, ref)
    assert row["variant"] == "n=2" and row["seeds"] == 3
    assert f"| {ref} minus | seeds | AUC difference |" in out
    assert f"| n=2 | 3 | {row['auc']:+.2f} +- {row['auc_se']:.2f}" in out, out
    # a standalone run's variant is named with its settings (adaptive(n_max=...,d=...)): a prefix
    # that names one variant is that variant
    assert ref != "adaptive" and cli.main(["compare", *map(str, two_runs), "--paired", "adaptive"]) == 0
    assert capsys.readouterr().out == out
    assert _exit_code(lambda: cli.main(["compare", *map(str, two_runs), "--paired", "n=7"])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("anstep: error: --paired: no variant 'n=7'"), err


def test_compare_until_takes_runs_of_different_lengths_at_one_budget(tmp_path, capsys):
    """``--until 200``: a 300-step run's final return is its evaluation at 200 and its AUC the mean
    over 100 and 200, as a 200-step run's are; the paired table cuts the same way; a budget before
    a run's first evaluation is one line, before anything is printed."""
    import csv

    def write(run, evals):
        run.mkdir()
        with (run / "metrics.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["chunk", "env_steps", "seed", "variant", "eval_return"])
            for seed in (0, 1):
                for chunk, (t, v) in enumerate(evals.items()):
                    w.writerow([chunk, t, seed, "adaptive" if run.name == "long" else "n=1", v + seed])

    write(tmp_path / "long", {100: 1.0, 200: 3.0, 300: 50.0})
    write(tmp_path / "short", {100: 2.0, 200: 2.0})
    runs = [str(tmp_path / "long"), str(tmp_path / "short")]
    assert cli.main(["compare", *runs]) == 0
    assert "| long | adaptive | 2 | 300 | 50.5 |" in capsys.readouterr().out
    assert cli.main(["compare", *runs, "--until", "200", "--paired", "adaptive"]) == 0
    out = capsys.readouterr().out
    assert "| long | adaptive | 2 | 200 | 3.5 |" in out and out.count("| 2.5 |") >= 1, out  # AUC (1.5 + 3.5) / 2
    assert "| short | n=1 | 2 | 200 | 2.5 |" in out
    assert "| n=1 | 2 | +0.00 +- 0.00 | 0/2 | +1.00 +- 0.00 | 2/2 |" in out, out
    assert cli.main(["compare", *runs, "--until", "50"]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err.count("\n") == 1 and "--until 50" in cap.err and "long" in cap.err


def test_bootstrap_band_brackets_the_mean():
    import numpy as np

    from anstep_jax import plotting

    x = np.random.default_rng(0).normal(size=(8, 5))
    lo, hi = plotting.bootstrap_ci(x)
    m = x.mean(axis=0)
    assert np.all(lo <= m) and np.all(m <= hi) and np.all(hi - lo > 0)


def test_out_under_a_file_and_png_in_a_missing_dir_are_one_line(two_runs, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert _exit_code(lambda: cli.main(["dqn", "--steps", "100", "--out", str(blocker / "sub")])) == 2
    assert "is a file, so the directory cannot be made" in capsys.readouterr().err
    missing = tmp_path / "no_dir" / "x.png"
    assert _exit_code(lambda: cli.main(["plot", str(two_runs[0]), "--png", str(missing)])) == 2
    assert "its directory does not exist" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing else written


def test_unknown_env_lists_only_the_envs_of_that_agent(capsys):
    assert _exit_code(lambda: cli.main(["dqn", "--env", "Nope", "--out", "x"])) == 2
    err = capsys.readouterr().err
    assert "CartPole-v1" in err and "Pendulum-v1" not in err and "halfcheetah" not in err
    assert _exit_code(lambda: cli.main(["sac", "--env", "Nope", "--out", "x"])) == 2
    err = capsys.readouterr().err
    assert "halfcheetah" in err and "CartPole-v1" not in err


def test_compare_identical_counts_bit_identical_rows_and_names_the_first_difference(two_runs, tmp_path, capsys):
    """A rerun of run_a is identical row for row (its timing columns aside); one changed value is
    the first difference, named; runs with no shared row, or a third run, are one line, exit 2."""
    from anstep_jax import plotting

    assert set(plotting.TIMING) == set(run_lib.TIMING_COLUMNS)
    a = two_runs[0]
    rerun = tmp_path / "rerun"
    run_lib.run("fake", fake.FakeConfig(out=str(rerun), seeds=3, progress=False), fake.make_fake_trainer)
    report = plotting.identical_rows(a, rerun)
    assert report["shared"] > 0 and report["identical"] == report["shared"] and report["first"] is None
    assert "sps" not in report["columns"] and "eval_return" in report["columns"]
    assert cli.main(["compare", str(a), str(rerun), "--identical"]) == 0
    assert f"{report['shared']} of {report['shared']} shared rows" in capsys.readouterr().out

    with (rerun / "metrics.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    rows[1]["loss"] = str(float(rows[1]["loss"]) + 1.0)
    with (rerun / "metrics.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    report = plotting.identical_rows(a, rerun)
    assert report["identical"] == report["shared"] - 1
    first = report["first"]
    assert (first["variant"], first["seed"], first["env_steps"], first["column"]) == (
        rows[1]["variant"], int(rows[1]["seed"]), int(rows[1]["env_steps"]), "loss")
    assert cli.main(["compare", str(a), str(rerun), "--identical"]) == 0
    assert "first difference:" in capsys.readouterr().out

    assert _exit_code(lambda: cli.main(["compare", *map(str, two_runs), "--identical"])) == 2
    assert "share no" in capsys.readouterr().err
    assert _exit_code(lambda: cli.main(["compare", str(a), str(rerun), str(a), "--identical"])) == 2
