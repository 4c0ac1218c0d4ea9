"""Evaluation report over rl-zoo3 or sweep log folders (tables in the paper's layout, rliable aggregates, plots).

Usage::

    python -m sb3_alix.evaluation.report --log-folder logs --algos td3_alix drqv2 \\
        --envs dmc-cheetah-run dmc-walker-run --out report/

Runs are read from rl-zoo3's ``<log-folder>/<algo>/<env>_<N>/evaluations.npz`` (run id ``N``) or from
a sweep's ``<log-folder>/<algo>/<env>/seed_<S>/<algo>/<env>_<N>/evaluations.npz`` (run id = seed ``S``,
:mod:`sb3_alix.layout`); ``EvalCallback`` writes ``timesteps`` in agent steps and ``results`` of shape
``(n_evals, n_episodes)``. Envs: ``dmc-*``, the fixtures, or ``atari100k-*`` games (not mixed with
the others), each of a suite (:mod:`sb3_alix.evaluation.suites`). Checkpoints are in environment
frames = agent steps x action repeat. A run's value at a checkpoint is the mean return of its last
evaluation at or before the checkpoint; a run whose last evaluation lies before the checkpoint has no
value there and is listed under "Missing / partial runs" instead of being averaged.

``report.md`` is the :data:`SECTIONS` in order, each a function of the :class:`Report` returning its
lines (and writing its plots). Every option is checked before anything is read or written
(:class:`ReportOptions`): a bad one exits 2 with one line, and no ``--out`` folder is made.
"""

from __future__ import annotations

import argparse
import sys
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from sb3_alix.algorithms import check_algo
from sb3_alix.checks import MAX_SEED, is_int, require
from sb3_alix.commands import check_options, option, parse_options, parser_for, run_command
from sb3_alix.envs.registration import PAPER_HARD_TASKS, PAPER_MEDIUM_TASKS, check_env_id
from sb3_alix.evaluation import score_ranges
from sb3_alix.evaluation.suites import SUITES, Suite, Table, format_frames, suite_of
from sb3_alix.layout import EVALUATIONS, MARKER, run_number, seed_folders, zoo_run_dirs

PROG = "python -m sb3_alix.evaluation.report"
EVAL_EXTRA = 'pip install "sb3-alix[eval]" (in this checkout: pip install -e ".[eval]")'

try:  # rliable and scipy: the 'eval' extra
    from rliable import plot_utils

    from sb3_alix.evaluation import aggregates
except ModuleNotFoundError as missing:
    needs = f"needs the 'eval' extra (no module named {missing.name!r}): {EVAL_EXTRA}"
    if __name__ == "__main__":
        sys.exit(f"{PROG}: error: {needs}")
    raise ModuleNotFoundError(f"sb3_alix.evaluation.report {needs}", name=missing.name) from None

matplotlib.use("Agg")
LOG_FOLDERS = (
    "train.py's log folder (-f; runs in <algo>/<env>_<N>/) or a sweep's --out (<algo>/<env>/seed_<S>/)"
)


def _frames(text: str) -> int | float:
    """``1e5`` -> 100000; a fraction stays a float (refused by :class:`ReportOptions`)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of frames") from None
    return int(value) if value.is_integer() else value


def _check_several(flag: str, values: Sequence, what: str, check: Callable[[Any], object]) -> None:
    """One or more distinct values, each passing ``check`` (its error prefixed with ``flag``)."""
    if isinstance(values, str) or not isinstance(values, Sequence) or not values:
        raise ValueError(f"{flag} = {values!r}: must be one or more {what}")
    for value in values:
        try:
            check(value)
        except ValueError as error:
            raise ValueError(f"{flag}: {error}") from None
    repeated = sorted({str(value) for value in values if list(values).count(value) > 1})
    if repeated:
        shown = " ".join(map(str, values))
        raise ValueError(f"{flag} = {shown}: {', '.join(repeated)} given twice; each must be distinct")


@dataclass(frozen=True, kw_only=True)
class ReportOptions:
    """The report's options, checked when made (one ValueError line naming the option, its value and what
    is allowed); nothing is read but the paths' existence."""

    log_folder: Path = option(help=LOG_FOLDERS)
    algos: tuple[str, ...] = option(help="algorithm keys, e.g. td3_alix drqv2", metavar="ALGO")
    envs: tuple[str, ...] = option(
        (*PAPER_MEDIUM_TASKS, *PAPER_HARD_TASKS),
        help="env ids: dmc-*, the fixtures, or atari100k-<game> (Atari games are reported apart)",
        metavar="ENV",
    )
    out: Path = option(Path("report"), help="folder of report.md and its plots (made if missing)")
    checkpoints: tuple[int, ...] | None = option(
        None, help="frames for every env, e.g. 1e5 2e5; None: each suite's", metavar="FRAMES", convert=_frames
    )
    action_repeat: int | None = option(
        None,
        at_least=1,
        help="frames per agent step for every env; None: each env's own (its suite reads it)",
    )
    reps: int = option(2000, at_least=1, help="bootstrap resamples")
    seed: int = option(0, at_least=0, at_most=MAX_SEED, help="seed of every bootstrap CI")

    def __post_init__(self) -> None:
        check_options(ReportOptions, vars(self))  # a command line's were checked when parsed; Python's here
        if not self.log_folder.is_dir():
            raise ValueError(f"--log-folder = {self.log_folder}: no such folder; allowed: {LOG_FOLDERS}")
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f"--out = {self.out}: is a file; allowed: a folder (made if missing)")
        _check_several("--algos", self.algos, "names", check_algo)
        _check_several("--envs", self.envs, "names", check_env_id)
        try:
            score_ranges.check_supported(list(self.envs))
        except ValueError as error:
            raise ValueError(f"--envs: {error}") from None
        if self.checkpoints is not None:
            _check_several(
                "--checkpoints",
                self.checkpoints,
                "frame counts",
                lambda f: require(is_int(f) and f > 0, "frames", f, "an int > 0"),
            )

    def action_repeat_of(self, suite: Suite) -> int:
        """``--action-repeat`` if given, else the suite's."""
        return suite.action_repeat() if self.action_repeat is None else self.action_repeat


@dataclass(frozen=True)
class Run:
    """One rl-zoo3 run: mean evaluation return per evaluation, indexed by frames."""

    algo: str
    env: str
    run_id: int
    path: Path
    frames: np.ndarray
    returns: np.ndarray

    def value_at(self, checkpoint: int) -> float | None:
        """Mean return of the last evaluation at or before ``checkpoint`` frames; None if the run stops earlier."""
        if self.frames.size == 0 or self.frames[-1] < checkpoint:
            return None
        return float(self.returns[np.searchsorted(self.frames, checkpoint, side="right") - 1])


def load_run(
    algo: str, env: str, run_id: int, path: Path, action_repeat: int, episode_length: int | None = None
) -> Run:
    """Read one ``evaluations.npz``; raises ValueError naming the file when its arrays are malformed.

    ``episode_length``: every evaluation episode must have this length (when ``ep_lengths`` is stored).
    """
    try:
        with np.load(path) as data:
            arrays = {key: np.asarray(data[key]) for key in data.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as error:
        raise ValueError(
            f"{path}: damaged, not a readable .npz ({type(error).__name__}); leave the run out (move "
            f"{path.parent} out of --log-folder) or re-run it"
        ) from None
    missing = {"timesteps", "results"} - set(arrays)
    if missing:
        raise ValueError(f"{path}: missing keys {sorted(missing)} (has {sorted(arrays)})")
    steps = np.asarray(arrays["timesteps"], dtype=np.int64).reshape(-1)
    results = np.asarray(arrays["results"], dtype=np.float64)
    lengths = arrays.get("ep_lengths")
    if episode_length is not None and lengths is not None and np.any(lengths != episode_length):
        raise ValueError(
            f"{path}: evaluation episodes of {sorted(set(lengths.ravel().tolist()))} steps; the {env} score "
            f"range assumes {episode_length}-step episodes (the default episode_length)"
        )
    if results.ndim == 1:
        results = results[:, None]
    if results.ndim != 2 or results.shape[0] != steps.size:
        raise ValueError(f"{path}: results shape {results.shape} does not match {steps.size} timesteps")
    if np.any(np.diff(steps) < 0):
        raise ValueError(f"{path}: timesteps are not sorted: {steps.tolist()}")
    return Run(algo, env, run_id, path, steps * action_repeat, results.mean(axis=1))


def run_folders(log_folder: Path, algo: str, env: str) -> tuple[list[tuple[int, Path]], list[str]]:
    """``(run id, rl-zoo3 run folder)`` of ``algo`` on ``env`` in either layout, and notes on odd folders."""
    found = [(run_number(p), p) for p in zoo_run_dirs(log_folder, algo, env)]
    seeds = seed_folders(log_folder, algo, env)
    if found and seeds:
        raise ValueError(
            f"{log_folder / algo} holds both rl-zoo3 run folders {env}_<N> and sweep folders {env}/seed_<S>; "
            "report them from separate log folders"
        )
    notes = []
    for seed, folder in seeds.items():
        inner = zoo_run_dirs(folder, algo, env)
        if len(inner) != 1:
            notes.append(
                f"`{algo}` / `{env}` seed {seed}: {len(inner)} rl-zoo3 run folders in `{folder / algo}`, "
                "expected one; skipped."
            )
            continue
        if not (folder / MARKER).is_file():
            notes.append(
                f"`{algo}` / `{env}` seed {seed}: no sweep completion marker in `{folder}` (running or "
                "failed); its evaluations so far are used."
            )
        found.append((seed, inner[0]))
    return found, notes


def load_runs(options: ReportOptions) -> tuple[dict[tuple[str, str], list[Run]], list[str]]:
    """All runs per ``(algo, env)`` sorted by run id, and notes on run folders without evaluations."""
    runs: dict[tuple[str, str], list[Run]] = {}
    notes: list[str] = []
    for algo in options.algos:
        for env in options.envs:
            suite = suite_of(env)
            found: list[Run] = []
            folders, folder_notes = run_folders(options.log_folder, algo, env)
            notes += folder_notes
            without: list[tuple[int, Path]] = []
            for run_id, folder in folders:
                npz = folder / EVALUATIONS
                if not npz.is_file():
                    without.append((run_id, folder))
                    continue
                repeat = options.action_repeat_of(suite)
                found.append(load_run(algo, env, run_id, npz, repeat, suite.episode_length))
            if not folders:
                notes.append(f"`{algo}` / `{env}`: no runs under `{options.log_folder / algo}`.")
            elif without:  # one note per algorithm and env, naming every run folder without evaluations
                listed = ", ".join(f"run {run_id} (`{folder}`)" for run_id, folder in without)
                consequence = "no runs to report" if not found else "those are left out"
                notes.append(
                    f"`{algo}` / `{env}`: no `evaluations.npz` in {len(without)} of its {len(folders)} run "
                    f"folders ({listed}); {consequence}."
                )
            runs[(algo, env)] = sorted(found, key=lambda r: r.run_id)
    return runs, notes


class Report:
    """The runs at their checkpoints, what is missing, and the options; the sections' one input."""

    def __init__(
        self, options: ReportOptions, runs: dict[tuple[str, str], list[Run]], notes: list[str]
    ) -> None:
        self.options, self.runs = options, runs
        self.algos, self.envs = list(options.algos), list(options.envs)
        self.custom = options.checkpoints is not None
        self.suites = [suite for suite in SUITES if any(env in suite.envs for env in self.envs)]
        custom = None if options.checkpoints is None else tuple(sorted(options.checkpoints))
        self.checkpoints: dict[str, tuple[int, ...]] = {}
        for env in self.envs:
            last = max(
                (int(r.frames[-1]) for a in self.algos for r in runs[(a, env)] if r.frames.size), default=0
            )
            self.checkpoints[env] = custom or suite_of(env).checkpoints(env, last)
        self.n_stages = len(next(iter(self.checkpoints.values())))
        self.missing = list(notes)
        max_seeds = max((len(r) for r in runs.values()), default=0)
        for (algo, env), env_runs in runs.items():
            for run in env_runs:
                for ckpt in self.checkpoints[env]:
                    if run.value_at(ckpt) is None:
                        last = format_frames(int(run.frames[-1])) if run.frames.size else "none"
                        self.missing.append(
                            f"`{algo}` / `{env}` run {run.run_id}: last evaluation at {last} frames, before the "
                            f"{format_frames(ckpt)}-frame checkpoint; excluded from that checkpoint's table "
                            "cell, averages and aggregates."
                        )
            if 0 < len(env_runs) < max_seeds:
                self.missing.append(
                    f"`{algo}` / `{env}`: {len(env_runs)} runs, fewer than the {max_seeds} of the fullest "
                    "algorithm/task; its cells rest on fewer seeds."
                )

    def values(self, algo: str, env: str, checkpoint: int) -> dict[int, float]:
        """``run_id -> return`` of the runs of ``algo`` on ``env`` that reach ``checkpoint`` frames."""
        values = {run.run_id: run.value_at(checkpoint) for run in self.runs[(algo, env)]}
        return {run_id: value for run_id, value in values.items() if value is not None}

    def blocks(self) -> dict[str, list[str]]:
        """Table blocks (their titles, :attr:`Suite.block`) with their envs, in command-line order."""
        out: dict[str, list[str]] = {}
        for env in self.envs:
            out.setdefault(suite_of(env).block(env, self.custom), []).append(env)
        return out

    def our_cells(
        self, env: str, checkpoint: int, normalised: bool, digits: int
    ) -> tuple[list[str], dict[str, float | None], dict[str, bool]]:
        """Our algorithms' cells (mean ± std over runs, † when runs are missing), their means (``None``:
        no value) and whether runs are missing, per algorithm; ``normalised``: of normalised scores."""
        cells, means, partial = [], {}, {}
        for algo in self.algos:
            vals = list(self.values(algo, env, checkpoint).values())
            if normalised:
                vals = [float(score_ranges.normalise(env, v)) for v in vals]
            means[algo] = float(np.mean(vals)) if vals else None
            n_runs = len(self.runs[(algo, env)])
            partial[algo] = len(vals) < n_runs
            cell = f"{np.mean(vals):.{digits}f} ± {np.std(vals):.{digits}f}" if vals else "missing"
            cells.append(cell + (f" ({len(vals)}/{n_runs} runs) †" if partial[algo] else ""))
        return cells, means, partial

    @cached_property
    def stages(self) -> list[tuple[dict[str, np.ndarray], dict[str, list[int]], list[str]]]:
        """Per stage: normalised ``(n_runs, n_tasks)`` matrices per algo from the run ids with a value on
        every env, those ids, and notes on the runs left out."""
        out = []
        for stage in range(self.n_stages):
            scores, ids, notes = {}, {}, []
            for algo in self.algos:
                per_env = [self.values(algo, env, self.checkpoints[env][stage]) for env in self.envs]
                all_ids = sorted(set().union(*per_env))
                complete = [i for i in all_ids if all(i in v for v in per_env)]
                dropped = sorted(set(all_ids) - set(complete))
                if dropped:
                    notes.append(
                        f"`{algo}` runs {dropped} lack a value on some task at stage {stage + 1}; excluded "
                        "from that stage's aggregates."
                    )
                if not complete:
                    notes.append(
                        f"`{algo}`: no run id complete on every task at stage {stage + 1}; not aggregated."
                    )
                    continue
                scores[algo] = np.array(
                    [
                        [score_ranges.normalise(e, v[i]) for e, v in zip(self.envs, per_env, strict=True)]
                        for i in complete
                    ]
                )
                ids[algo] = complete
            out.append((scores, ids, notes))
        return out

    def frames_label(self, envs: list[str], stage: int) -> str:
        """``3M frames``, or per env (``150 frames on pixel-reach, 300 frames on ...``) when they differ."""
        ckpts = [self.checkpoints[env][stage] for env in envs]
        if len(set(ckpts)) == 1:
            return f"{format_frames(ckpts[0])} frames"
        return ", ".join(f"{format_frames(c)} frames on {env}" for env, c in zip(envs, ckpts, strict=True))

    def stage_label(self, stage: int) -> str:
        """E.g. ``stage 2 (3M frames on medium tasks, 30M frames on hard tasks)``."""
        parts = []
        for block, envs in self.blocks().items():
            one = len({self.checkpoints[env][stage] for env in envs}) == 1
            parts.append(f"{self.frames_label(envs, stage)}{f' on {block}' if one else ''}")
        return f"stage {stage + 1} ({', '.join(parts)})"

    def paired(self, x: str, y: str, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """Returns of ``x`` and ``y`` paired by task and run id (the seed) at ``stage``."""
        xs, ys = [], []
        for env in self.envs:
            vx = self.values(x, env, self.checkpoints[env][stage])
            vy = self.values(y, env, self.checkpoints[env][stage])
            for run_id in sorted(set(vx) & set(vy)):
                xs.append(vx[run_id])
                ys.append(vy[run_id])
        return np.array(xs), np.array(ys)


def _interval(iv: aggregates.Interval) -> str:
    return f"{iv.point:.3f} [{iv.low:.3f}, {iv.high:.3f}]"


def _row(name: str, cells: Sequence[str]) -> str:
    return f"| {name} | " + " | ".join(cells) + " |"


def _table_head(first: str, header: Sequence[str]) -> list[str]:
    return [_row(first, header), "|---" * (len(header) + 1) + "|"]


def task_table(report: Report, table: Table, envs: list[str], stage: int) -> list[str]:
    """One of a suite's per-task tables (:class:`~sb3_alix.evaluation.suites.Table`) at ``stage``."""
    header = [r.header for r in table.references] + [f"{a} (ours)" for a in report.algos]
    lines = ([table.title, ""] if table.title else []) + _table_head(table.rows, header)
    columns: list[list[float | None]] = [[] for _ in header]
    partial = dict.fromkeys(report.algos, False)
    for env in envs:
        checkpoint = report.checkpoints[env][stage]
        references = [r.cell(env, checkpoint) for r in table.references]
        ours, means, missing = report.our_cells(env, checkpoint, table.normalised, table.digits)
        values = [None if c is None else c[0] for c in references] + list(means.values())
        for column, value in zip(columns, values, strict=True):
            column.append(value)
        partial = {a: partial[a] or missing[a] for a in report.algos}
        lines.append(_row(env, ["—" if c is None else c[1] for c in references] + ours))
    marks = [""] * len(table.references) + [" †" if partial[a] else "" for a in report.algos]
    for name, statistic in table.summaries:
        cells = [
            "n/a" if any(v is None for v in column) else f"{statistic(column):.{table.summary_digits}f}{mark}"
            for column, mark in zip(columns, marks, strict=True)
        ]
        lines.append(_row(name, cells))
    return lines


def header(report: Report) -> list[str]:
    """The title and what the cells are: frames, the reference columns of each suite, the marks."""
    repeats = {suite.name: report.options.action_repeat_of(suite) for suite in report.suites}
    if len(set(repeats.values())) == 1:
        repeat = f"{next(iter(repeats.values()))} (action repeat)"
    else:
        repeat = "the action repeat (" + ", ".join(f"{r} on {name}" for name, r in repeats.items()) + ")"
    clauses = "".join(f"; {suite.clause}" for suite in report.suites if suite.clause)
    notes = "".join(f"{suite.note} " for suite in report.suites if suite.note)
    title = report.suites[0].title if len(report.suites) == 1 else "Evaluation report"
    return [
        f"# {title}",
        "",
        f"Runs from `{report.options.log_folder}`; frames = agent steps x {repeat}. Our cells are mean ± "
        "std (numpy, ddof=0) over runs of each run's mean evaluation return at the last evaluation at or "
        f"before the checkpoint{clauses}. {notes}† marks cells that use fewer runs than were found (see "
        "*Missing / partial runs*); an average is `n/a` when a task has no value in that column.",
    ]


def per_task_returns(report: Report) -> list[str]:
    """Per block and stage, the block's suite's tables."""
    lines = ["## Per-task returns"]
    for block, envs in report.blocks().items():
        for stage in range(report.n_stages):
            lines += ["", f"### {block[0].upper()}{block[1:]}, {report.frames_label(envs, stage)}", ""]
            for k, table in enumerate(suite_of(envs[0]).tables):
                lines += [""] * (k > 0) + task_table(report, table, envs, stage)
    return lines


def runs_per_checkpoint(report: Report) -> list[str]:
    """How many runs each algorithm has per task, and how many reach each stage."""
    lines = ["## Runs per checkpoint", ""]
    lines += _table_head(
        "Algorithm", ["Task", "Runs", *(f"reaching stage {s + 1}" for s in range(report.n_stages))]
    )
    for algo in report.algos:
        for env in report.envs:
            counts = [str(len(report.values(algo, env, c))) for c in report.checkpoints[env]]
            lines.append(_row(algo, [env, str(len(report.runs[(algo, env)])), *counts]))
    return lines


def aggregate_metrics(report: Report) -> list[str]:
    """Per stage: rliable's aggregates with CIs and plots, probability of improvement, Wilcoxon tests."""
    suites = report.suites
    if len(suites) == 1:
        normalisation = suites[0].normalisation
    else:
        normalisation = (
            "return / maximum return (" + ", ".join(f"{s.max_return:g} on {s.name}" for s in suites) + ")"
        )
    lines = [
        "## Aggregate metrics (rliable)",
        "",
        f"Normalised score = {normalisation} over all {len(report.envs)} tasks; 95% stratified-bootstrap CIs "
        f"({report.options.reps} resamples). Only run ids with a value on every task enter a stage's aggregates.",
    ]
    for stage in range(report.n_stages):
        label = report.stage_label(stage)
        lines += ["", f"### {label[0].upper()}{label[1:]}", ""] + stage_aggregates(report, stage, label)
    return lines


def stage_aggregates(report: Report, stage: int, label: str) -> list[str]:
    """One stage of :func:`aggregate_metrics`."""
    scores, ids, _ = report.stages[stage]
    if not scores:
        return ["No algorithm has a run complete on every task; nothing to aggregate."]
    reps, seed, out = report.options.reps, report.options.seed, report.options.out
    results = aggregates.aggregate_intervals(scores, reps=reps, seed=seed)
    lines = _table_head("Algorithm", ["Runs", *aggregates.AGGREGATE_METRICS])
    for algo, res in results.items():
        lines.append(
            _row(algo, [str(len(ids[algo])), *(_interval(res[m]) for m in aggregates.AGGREGATE_METRICS)])
        )
    agg_png, prof_png = f"aggregates_stage{stage + 1}.png", f"performance_profile_stage{stage + 1}.png"
    xlabel = report.suites[0].score
    colors = _colors(report.algos)
    plot_aggregates(results, out / agg_png, label, xlabel, colors)
    plot_profiles(scores, out / prof_png, label, reps, seed, xlabel, colors)
    lines += ["", f"![aggregates]({agg_png})", "", f"![performance profile]({prof_png})"]
    pairs = [(x, y) for x in scores for y in scores if x != y]
    if pairs:
        columns = ["Y", "P(X > Y) [95% CI]", "Wilcoxon statistic", "Wilcoxon p", "Pairs"]
        lines += ["", *_table_head("X", columns)]
    for x, y in pairs:
        poi = aggregates.probability_of_improvement(scores[x], scores[y], reps=reps, seed=seed)
        px, py = report.paired(x, y, stage)
        if px.size == 0 or np.all(px == py):
            stat, p = "n/a", "n/a (no non-zero paired difference)"
        else:
            w, pv = aggregates.wilcoxon_test(px[None, :], py[None, :])
            stat, p = f"{w:.1f}", f"{pv:.4g}"
        lines.append(_row(x, [y, _interval(poi), stat, p, str(px.size)]))
    notes = [suite.stage_note(report.envs, report.custom, stage) for suite in report.suites]
    return lines + [line for note in notes if note for line in ("", note)]


def learning_curves(report: Report) -> list[str]:
    """``learning_curves.png``: :func:`plot_learning_curves`."""
    plot_learning_curves(report, report.options.out / "learning_curves.png")
    return ["## Learning curves", "", "![learning curves](learning_curves.png)"]


def missing_runs(report: Report) -> list[str]:
    """Run folders without evaluations, absent runs, runs short of a checkpoint, runs out of aggregates."""
    missing = report.missing + [note for _, _, notes in report.stages for note in notes]
    lines = ["## Missing / partial runs", ""]
    return lines + ([f"- {m}" for m in missing] if missing else ["None: every run reaches every checkpoint."])


SECTIONS: tuple[Callable[[Report], list[str]], ...] = (
    header,
    per_task_returns,
    runs_per_checkpoint,
    aggregate_metrics,
    learning_curves,
    missing_runs,
)


def _colors(algos: Sequence[str]) -> dict[str, str]:
    """Matplotlib's colour cycle by algorithm, the same in every plot."""
    return {algo: f"C{k}" for k, algo in enumerate(algos)}


def plot_aggregates(
    results: dict[str, dict[str, aggregates.Interval]], path: Path, title: str, xlabel: str, colors: dict
) -> None:
    """rliable's interval estimates: per aggregate metric, each algorithm's point estimate and CI."""
    metrics = aggregates.AGGREGATE_METRICS
    points = {algo: np.array([res[m].point for m in metrics]) for algo, res in results.items()}
    cis = {
        algo: np.array([[res[m].low for m in metrics], [res[m].high for m in metrics]])
        for algo, res in results.items()
    }
    height = max(1.2, 0.5 * len(results))  # inches; rliable's labels sit at fractions of it
    fig, _ = plot_utils.plot_interval_estimates(
        points, cis, metrics, colors=colors, xlabel=xlabel, row_height=height / len(results),
        max_ticks=3, xlabel_y_coordinate=-0.6 / height, wspace=0.25,
    )  # fmt: skip
    fig.suptitle(title, y=1 + 0.5 / height)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def plot_profiles(
    scores: dict[str, np.ndarray], path: Path, title: str, reps: int, seed: int, xlabel: str, colors: dict
) -> None:
    """rliable's score-distribution performance profiles with CI bands, over [0, 1] or the scores' range."""
    values = np.concatenate([m.ravel() for m in scores.values()])
    taus = np.linspace(min(0.0, float(values.min())), max(1.0, float(values.max())), 101)
    profiles, cis = aggregates.performance_profiles(scores, taus, reps=reps, seed=seed)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    plot_utils.plot_performance_profiles(
        profiles, taus, performance_profile_cis=cis, ax=ax, colors=colors, xlabel=rf"{xlabel} $\tau$",
        labelsize="medium", ticklabelsize="medium", legend=True, legendsize="small",
    )  # fmt: skip
    ax.set_title(title)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def plot_learning_curves(report: Report, path: Path) -> None:
    """Mean evaluation return vs frames per task, shaded ± 1 std over the runs covering each frame
    (rliable plots aggregate curves only)."""
    n = len(report.envs)
    ncols = min(3, n)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
    for ax, env in zip(axes.flat, report.envs, strict=False):
        for algo, color in _colors(report.algos).items():
            env_runs = [r for r in report.runs[(algo, env)] if r.frames.size]
            if not env_runs:
                continue
            grid = np.unique(np.concatenate([r.frames for r in env_runs]))
            curves = np.full((len(env_runs), grid.size), np.nan)
            for i, run in enumerate(env_runs):
                inside = (grid >= run.frames[0]) & (grid <= run.frames[-1])
                curves[i, inside] = np.interp(grid[inside], run.frames, run.returns)
            mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            ax.plot(grid, mean, color=color, label=f"{algo} ({len(env_runs)} runs)")
            ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2)
        for ckpt in report.checkpoints[env]:
            ax.axvline(ckpt, color="grey", linestyle=":", linewidth=1)
        ax.set_title(env)
        ax.set_xlabel("frames")
        ax.set_ylabel("evaluation return")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(options: ReportOptions) -> Path:
    """Write ``report.md`` (:data:`SECTIONS`) and its PNG plots into ``options.out``; returns its path.
    Unreadable or absent runs raise a one-line ValueError before ``options.out`` is made."""
    runs, notes = load_runs(options)
    if not any(runs.values()):
        envs = options.envs
        named = " ".join(envs) if len(envs) <= 3 else f"the {len(envs)} --envs"
        raise ValueError(
            f"--log-folder = {options.log_folder}: no evaluations of {' '.join(options.algos)} on {named} in "
            f"it; allowed: {LOG_FOLDERS}"
        )
    report = Report(options, runs, notes)
    options.out.mkdir(parents=True, exist_ok=True)
    path = options.out / "report.md"
    path.write_text("\n\n".join("\n".join(section(report)) for section in SECTIONS) + "\n")
    return path


PARSER = parser_for(ReportOptions, PROG, __doc__.splitlines()[0])


def main(argv: Sequence[str] | None = None) -> Path:
    """Command-line entry point: writes the report, prints and returns its path; a bad input exits 2
    with one line (:func:`sb3_alix.commands.run_command`)."""
    written: list[Path] = []

    def run(args: list[str]) -> None:
        written.append(write_report(parse_options(ReportOptions, args, PARSER)))
        print(written[0])

    status = run_command(PROG, run, argv)
    if status:
        raise SystemExit(status)
    return written[0]


if __name__ == "__main__":
    main()
