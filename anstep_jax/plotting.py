"""Learning curves and final-return tables from run directories (``metrics.csv``)."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

# metrics.csv columns that are not a per-chunk number to plot against env steps
NOT_PLOTTABLE = ("chunk", "env_steps", "seed", "variant", "eval_env_steps")


def read_curves(run_dir: Path | str, column: str = "eval_return") -> dict[str, dict[int, dict[int, float]]]:
    """``{variant: {seed: {env_steps: value}}}`` of one metrics.csv column (default the evaluation
    return).  The evaluation return is placed at the env steps of the evaluated policy
    (``eval_env_steps``, where the run has it); a training metric (``mean_n_effective``,
    ``mean_trace_reach``, ``loss``, ...: a mean over the chunk) at the chunk's end.  Blank cells (a
    column added after the run was made) are left out."""
    out: dict[str, dict[int, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    with (Path(run_dir) / "metrics.csv").open() as fh:
        for row in csv.DictReader(fh):
            if not row.get(column):
                continue
            at_eval = column == "eval_return" and row.get("eval_env_steps")
            steps = int(row["eval_env_steps"] if at_eval else row["env_steps"])
            out[row["variant"]][int(row["seed"])][steps] = float(row[column])
    return out


def metric_columns(run_dir: Path | str) -> list[str]:
    """The columns of a run's metrics.csv that :func:`read_curves` can plot (those with a value)."""
    with (Path(run_dir) / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    names = list(rows[0]) if rows else []
    return [c for c in names if c not in NOT_PLOTTABLE and any(r.get(c) for r in rows)]


def merge_curves(run_dirs, column: str = "eval_return") -> dict[str, dict[int, dict[int, float]]]:
    """``read_curves`` of several runs of one task, a variant's seeds pooled across them (more
    seeds of a cell, run later as a program of their own). A seed of one variant in two runs is an
    error: the runs would be counted twice."""
    out: dict[str, dict[int, dict[int, float]]] = {}
    came_from: dict[tuple[str, int], Path] = {}
    for run_dir in run_dirs:
        for variant, seeds in read_curves(run_dir, column).items():
            pooled = out.setdefault(variant, {})
            twice = sorted(set(pooled) & set(seeds))
            if twice:
                raise ValueError(f"variant {variant!r} has seed {twice[0]} in two programs "
                                 f"({came_from[variant, twice[0]]} and {Path(run_dir)})")
            pooled.update(seeds)
            came_from.update({(variant, seed): Path(run_dir) for seed in seeds})
    return out


def bootstrap_ci(values: np.ndarray, axis: int = 0, reps: int = 1000, level: float = 0.95,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of the mean over ``axis`` (seeds)."""
    values = np.asarray(values, np.float64)
    rng = np.random.default_rng(seed)
    n = values.shape[axis]
    idx = rng.integers(0, n, size=(reps, n))
    means = np.take(values, idx, axis=axis).mean(axis=axis + 1)
    lo, hi = np.percentile(means, [100 * (1 - level) / 2, 100 * (1 + level) / 2], axis=0)
    return lo, hi


def stratified_bootstrap_ci(groups, statistic, reps: int = 1000, level: float = 0.95,
                            seed: int = 0) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over tasks, resampling seeds within each task only.

    ``groups`` holds one tuple of per-seed arrays per task (e.g. one variant's normalised final
    returns, or adaptive's and the best fixed n's); each array is resampled with replacement on its
    own, so a resample never moves a seed from one task to another (the stratified bootstrap of
    Agarwal et al. 2021). ``statistic`` maps the list of resampled tuples to a number. With one task
    and one array, the draws are those of :func:`bootstrap_ci` with the same ``seed``."""
    rng = np.random.default_rng(seed)
    groups = [tuple(np.asarray(a, np.float64) for a in g) for g in groups]
    draws = [tuple(rng.integers(0, len(a), size=(reps, len(a))) for a in g) for g in groups]
    stats = [statistic([tuple(a[i[r]] for a, i in zip(g, d, strict=True))
                        for g, d in zip(groups, draws, strict=True)]) for r in range(reps)]
    lo, hi = np.percentile(stats, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(lo), float(hi)


def curve_arrays(seed_curves: dict[int, dict[int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Steps common to all seeds and the [seeds, steps] return matrix."""
    steps = sorted(set.intersection(*(set(c) for c in seed_curves.values())))
    mat = np.array([[seed_curves[s][t] for t in steps] for s in sorted(seed_curves)])
    return np.array(steps), mat


def plot_curves(run_dirs, png_path, title: str = "", prefix_runs: bool = True,
                column: str = "eval_return") -> Path:
    """Mean eval return (or another metrics.csv ``column``) and 95% bootstrap band over seeds for
    every (run, variant)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    multi = prefix_runs and len(run_dirs) > 1
    if prefix_runs:  # one curve per (run, variant)
        curves = [(f"{Path(d).name}: {v}" if multi else v, seeds) for d in run_dirs
                  for v, seeds in read_curves(d, column).items()]
    else:  # one curve per variant, its seeds pooled across the runs
        curves = list(merge_curves(run_dirs, column).items())
    for label, seeds in curves:
        steps, mat = curve_arrays(seeds)
        if len(steps) == 0:
            continue
        mean = mat.mean(axis=0)
        lo, hi = bootstrap_ci(mat) if mat.shape[0] > 1 else (mean, mean)
        (line,) = ax.plot(steps, mean, label=f"{label} ({mat.shape[0]} seeds)")
        ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("environment steps per seed")
    ax.set_ylabel("evaluation return" if column == "eval_return" else column)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    png_path = Path(png_path)
    fig.savefig(png_path)
    plt.close(fig)
    return png_path


def iqm(x) -> float:
    """Interquartile mean: the mean of the middle half of the sorted values, the 25% trimmed mean
    (``scipy.stats.trim_mean(x, 0.25)``; Agarwal et al. 2021); all of them for fewer than 4."""
    x = np.sort(np.asarray(x, np.float64).ravel())
    n = len(x)
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    return float(x[lo:hi].mean()) if hi > lo else float(x.mean())


def area_under_curve(eval_returns) -> float:
    """Area under the learning curve as the mean evaluation return over all evaluation points and
    seeds (``eval_returns`` [seeds, evaluations], evaluations evenly spaced in env steps): the one
    definition used by ``anstep compare``, ``make results`` and the TPE objective."""
    return float(np.mean(np.asarray(eval_returns, np.float64)))


def curves_until(curves: dict[str, dict[int, dict[int, float]]], until: int | None):
    """``curves`` (``read_curves`` / ``merge_curves``) with only the evaluations at or before
    ``until`` env steps (all of them for None): runs of different lengths compared at one budget,
    the last evaluation up to it taken as final and the area under the curve taken up to it."""
    if until is None:
        return curves
    return {variant: {seed: {t: v for t, v in points.items() if t <= until} for seed, points in seeds.items()}
            for variant, seeds in curves.items()}


def final_table(run_dirs, until: int | None = None) -> list[dict]:
    """One row per (run, variant): final eval return mean, 95% CI, IQM, area under the curve
    (with ``until``: of the evaluations at or before that many env steps, :func:`curves_until`)."""
    rows = []
    for run_dir in run_dirs:
        for variant, seeds in curves_until(read_curves(run_dir), until).items():
            steps, mat = curve_arrays(seeds)
            if len(steps) == 0:
                continue
            final = mat[:, -1]
            lo, hi = bootstrap_ci(final[:, None])
            rows.append(dict(run=str(run_dir), variant=variant, seeds=mat.shape[0],
                             env_steps=int(steps[-1]), final_mean=float(final.mean()),
                             ci_low=float(lo[0]), ci_high=float(hi[0]), iqm=iqm(final),
                             auc=area_under_curve(mat)))
    return rows


def paired_differences(curves: dict[str, dict[int, dict[int, float]]], reference: str) -> list[dict]:
    """Seed-by-seed differences ``reference - variant`` of the area under the curve and of the final
    return, for every other variant of ``curves`` (``read_curves`` / ``merge_curves``).

    Variants of one program share each seed's keys, so pairing by seed removes the seed's own
    luck from the comparison. Only seeds both variants have, and evaluation points both have on all
    of them, enter; a variant with fewer than two such seeds is left out (no standard error).
    Per variant: ``seeds``, ``env_steps`` (the last common evaluation point) and, for ``auc`` and
    ``final``, the mean difference, its standard error (``*_se``) and the number of seeds on
    which ``reference`` is ahead (``*_wins``)."""
    if reference not in curves:
        raise ValueError(f"no variant {reference!r} (the variants are {', '.join(curves)})")
    ref = curves[reference]
    rows = []
    for variant, seeds in curves.items():
        common = sorted(set(ref) & set(seeds)) if variant != reference else []
        if len(common) < 2:
            continue
        steps = sorted(set.intersection(*(set(c[s]) for c in (ref, seeds) for s in common)))
        if not steps:
            continue
        a = np.array([[ref[s][t] for t in steps] for s in common], np.float64)
        b = np.array([[seeds[s][t] for t in steps] for s in common], np.float64)
        row = dict(variant=variant, seeds=len(common), env_steps=int(steps[-1]))
        for name, diff in (("auc", a.mean(axis=1) - b.mean(axis=1)), ("final", a[:, -1] - b[:, -1])):
            row[name] = float(diff.mean())
            row[f"{name}_se"] = float(diff.std(ddof=1) / np.sqrt(len(diff)))
            row[f"{name}_wins"] = int((diff > 0).sum())
        rows.append(row)
    return rows


def format_paired(rows: list[dict], reference: str) -> str:
    """Markdown table of ``paired_differences``: mean +- SE (in SEs), and seeds where the
    reference is ahead."""
    def cell(r, name):
        se = r[f"{name}_se"]
        ratio = f", {r[name] / se:+.1f} SE" if se > 0 else ""
        return f"{r[name]:+.2f} +- {se:.2f}{ratio} | {r[f'{name}_wins']}/{r['seeds']}"

    lines = [f"| {reference} minus | seeds | AUC difference | ahead | final difference | ahead |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['variant']} | {r['seeds']} | {cell(r, 'auc')} | {cell(r, 'final')} |" for r in rows]
    return "\n".join(lines)


def format_table(rows: list[dict]) -> str:
    head = "| run | variant | seeds | env steps | final return (mean) | 95% CI | IQM | AUC (mean over evals) |"
    sep = "|---|---|---|---|---|---|---|---|"
    lines = [head, sep]
    for r in rows:
        lines.append(
            f"| {Path(r['run']).name} | {r['variant']} | {r['seeds']} | {r['env_steps']} | "
            f"{r['final_mean']:.1f} | [{r['ci_low']:.1f}, {r['ci_high']:.1f}] | {r['iqm']:.1f} | {r['auc']:.1f} |"
        )
    return "\n".join(lines)


TIMING = ("sps", "wall_s")  # the only columns two identical runs differ in (run.TIMING_COLUMNS is this)


def identical_rows(run_a: Path | str, run_b: Path | str) -> dict:
    """Which evaluation rows of two runs are the same, bit for bit.

    Rows are matched on (variant, seed, env_steps); every column both runs have, timing aside,
    is compared as metrics.csv writes it (float32's shortest round-trip text, so equal text is
    equal bits). Returns the columns compared, the shared rows, per variant ``[identical,
    shared]``, the rows only one run has, and the first differing row's first differing column
    (or None)."""
    def rows(run_dir):
        with (Path(run_dir) / "metrics.csv").open(newline="") as fh:
            return {(r["variant"], int(r["seed"]), int(r["env_steps"])): r for r in csv.DictReader(fh)}

    a, b = rows(run_a), rows(run_b)
    shared = sorted(a.keys() & b.keys())
    columns = [c for c in next(iter(a.values()), {}) if c in next(iter(b.values()), {}) and c not in TIMING]
    per_variant, first = {}, None
    for key in shared:
        differ = [c for c in columns if a[key][c] != b[key][c]]
        counts = per_variant.setdefault(key[0], [0, 0])
        counts[0] += not differ
        counts[1] += 1
        if differ and first is None:
            first = dict(variant=key[0], seed=key[1], env_steps=key[2], column=differ[0],
                         a=a[key][differ[0]], b=b[key][differ[0]])
    return dict(columns=columns, shared=len(shared), identical=sum(c[0] for c in per_variant.values()),
                per_variant=per_variant, only_a=len(a.keys() - b.keys()), only_b=len(b.keys() - a.keys()),
                first=first)


def format_identical(report: dict, run_a: str, run_b: str) -> str:
    """``identical_rows`` as a line, a table per variant and the first difference."""
    a, b = str(run_a), str(run_b)  # as given: two runs of one name differ in their folders
    lines = [f"{a} against {b}: {report['identical']} of {report['shared']} shared rows (variant, seed, "
             f"evaluation) identical in all {len(report['columns'])} columns but {', '.join(TIMING)}",
             "", "| variant | shared rows | identical |", "|---|---|---|"]
    lines += [f"| {v} | {n} | {same} |" for v, (same, n) in report["per_variant"].items()]
    f = report["first"]
    if f:
        lines += ["", f"first difference: {f['variant']}, seed {f['seed']}, {f['env_steps']:,} env steps: "
                      f"{f['column']} {f['a']} against {f['b']}"]
    if report["only_a"] or report["only_b"]:
        lines += ["", f"rows in only one run: {report['only_a']} in {a}, {report['only_b']} in {b}"]
    return "\n".join(lines)
