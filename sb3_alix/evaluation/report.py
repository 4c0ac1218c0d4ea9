"""Evaluation report over rl-zoo3 or sweep log folders (tables in the paper's layout, rliable aggregates, plots).

Usage::

    python -m sb3_alix.evaluation.report --log-folder logs --algos td3_alix drqv2 \\
        --envs dmc-cheetah-run dmc-walker-run --out report/

Runs are read from rl-zoo3's ``<log-folder>/<algo>/<env>_<N>/evaluations.npz`` (run id ``N``) or from
a sweep's ``<log-folder>/<algo>/<env>/seed_<S>/<algo>/<env>_<N>/evaluations.npz`` (run id = seed ``S``,
:mod:`sb3_alix.runs.sweep`); ``EvalCallback`` writes ``timesteps`` in agent steps and ``results`` of shape
``(n_evals, n_episodes)``. Envs: ``dmc-*``, the fixtures, or ``atari100k-*`` games (not mixed with
the others; normalisation: :mod:`sb3_alix.evaluation.score_ranges`). Checkpoints are in environment
frames = agent steps x action repeat. A run's value at a checkpoint is the mean return of its last
evaluation at or before the checkpoint; a run whose last evaluation lies before the checkpoint has no
value there and is listed under "Missing / partial runs" instead of being averaged.

Every input is checked before anything is read or written: a bad one exits 2 with one line naming the
option, the value and what is allowed (:func:`check_inputs`), and no ``--out`` folder is made.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from sb3_alix.algorithms import check_algo
from sb3_alix.arguments import AT_LEAST_1, POSITIVE, Bounds
from sb3_alix.commands import SEED_BOUNDS, OneLineParser
from sb3_alix.envs.atari import ACTION_REPEAT as ATARI_ACTION_REPEAT
from sb3_alix.envs.registration import EASY_TASKS, PAPER_HARD_TASKS, PAPER_MEDIUM_TASKS, check_env_id
from sb3_alix.evaluation import aggregates, score_ranges
from sb3_alix.evaluation.atari_scores import (
    PAPER_ATARI_SCORES,
    PAPER_HNS_MEAN_MEDIAN,
    RANDOM_HUMAN_SCORES,
    canonical_game,
    hns_mean_median,
)
from sb3_alix.evaluation.reference_dmc import (
    ALGORITHMS,
    HARD_CHECKPOINTS,
    MEDIUM_CHECKPOINTS,
    PAPER_DMC_RESULTS,
    PAPER_WILCOXON_P_VALUES,
)
from sb3_alix.evaluation.score_ranges import FIXTURE_REFERENCES, REFERENCE_POLICIES, is_atari, is_fixture
from sb3_alix.layout import EVALUATIONS, MARKER, run_number, seed_folders, zoo_run_dirs

matplotlib.use("Agg")

PROG = "python -m sb3_alix.evaluation.report"
LOG_FOLDERS = (
    "train.py's log folder (-f; runs in <algo>/<env>_<N>/) or a sweep's --out (<algo>/<env>/seed_<S>/)"
)

DMC_ACTION_REPEAT = 2
FIXTURE_ACTION_REPEAT = 1
EASY_CHECKPOINTS = (500_000, 1_000_000)
"""The easy tasks are not in the paper: DrQ-v2's budget of 1M frames (zoo_configs: 500k agent steps)."""
ATARI_CHECKPOINTS = (400_000,)
"""Atari 100k: the paper reports the final scores only, after 100k agent steps = 400k frames."""
GROUP_TITLES = {
    "medium": "medium tasks",
    "hard": "hard tasks",
    "easy": "easy tasks",
    "other": "other DMC tasks",
    "custom": "custom tasks",
    "fixture": "fixture tasks",
    "atari": "Atari 100k games",
}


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


def default_checkpoints(env: str) -> tuple[int, ...]:
    """Checkpoints (frames) of ``env``: the paper's (hard tasks 15M/30M, Atari 400k, other DMC tasks
    1.5M/3M), the easy tasks' 0.5M/1M."""
    if is_atari(env):
        return ATARI_CHECKPOINTS
    if env in PAPER_HARD_TASKS:
        return HARD_CHECKPOINTS
    return EASY_CHECKPOINTS if env in EASY_TASKS else MEDIUM_CHECKPOINTS


def fixture_checkpoints(env: str, runs: Sequence[Run]) -> tuple[int, int]:
    """Fixtures have no paper budget: 50% and 100% of the longest run's last evaluation (frames)."""
    last = max((int(run.frames[-1]) for run in runs if run.frames.size), default=0)
    if last <= 0:
        raise ValueError(f"no evaluations of {env} to take its default checkpoints from; pass --checkpoints")
    return max(1, last // 2), last


def task_group(env: str, custom: bool) -> str:
    """Table block of ``env`` (a key of :data:`GROUP_TITLES`): ``fixture``, ``atari``, else the DMC
    ``medium`` / ``hard`` / ``easy`` / ``other`` split, or ``custom`` for custom checkpoints."""
    if is_fixture(env):
        return "fixture"
    if is_atari(env):
        return "atari"
    if custom:
        return "custom"
    if env in PAPER_HARD_TASKS:
        return "hard"
    if env in PAPER_MEDIUM_TASKS:
        return "medium"
    return "easy" if env in EASY_TASKS else "other"


def action_repeat_of(env: str, override: int | None) -> int:
    """``override`` if given, else 2 on DMC, 4 on Atari and 1 on the fixtures (one frame per step)."""
    if override is not None:
        return override
    if is_atari(env):
        return ATARI_ACTION_REPEAT
    return FIXTURE_ACTION_REPEAT if is_fixture(env) else DMC_ACTION_REPEAT


def load_run(
    algo: str, env: str, run_id: int, path: Path, action_repeat: int, episode_length: int | None = None
) -> Run:
    """Read one ``evaluations.npz``; raises ValueError naming the file when its arrays are malformed.

    ``episode_length``: every evaluation episode must have this length (when ``ep_lengths`` is stored).
    """
    with np.load(path) as data:
        missing = {"timesteps", "results"} - set(data.files)
        if missing:
            raise ValueError(f"{path}: missing keys {sorted(missing)} (has {sorted(data.files)})")
        steps = np.asarray(data["timesteps"], dtype=np.int64).reshape(-1)
        results = np.asarray(data["results"], dtype=np.float64)
        lengths = np.asarray(data["ep_lengths"]) if "ep_lengths" in data.files else None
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


def load_runs(
    log_folder: Path, algos: Sequence[str], envs: Sequence[str], action_repeat: int | None = None
) -> tuple[dict[tuple[str, str], list[Run]], list[str]]:
    """All runs per ``(algo, env)`` sorted by run id, and notes on run folders without evaluations.

    ``action_repeat``: for every env; by default per env (:func:`action_repeat_of`).
    """
    runs: dict[tuple[str, str], list[Run]] = {}
    notes: list[str] = []
    for algo in algos:
        for env in envs:
            found: list[Run] = []
            folders, folder_notes = run_folders(log_folder, algo, env)
            notes += folder_notes
            length = score_ranges.FIXTURE_EPISODE_LENGTH if is_fixture(env) else None
            without: list[tuple[int, Path]] = []
            for run_id, folder in folders:
                npz = folder / EVALUATIONS
                if not npz.is_file():
                    without.append((run_id, folder))
                    continue
                repeat = action_repeat_of(env, action_repeat)
                found.append(load_run(algo, env, run_id, npz, repeat, length))
            if not folders:
                notes.append(f"`{algo}` / `{env}`: no runs under `{log_folder / algo}`.")
            elif without:  # one note per algorithm and env, naming every run folder without evaluations
                listed = ", ".join(f"run {run_id} (`{folder}`)" for run_id, folder in without)
                consequence = "no runs to report" if not found else "those are left out"
                notes.append(
                    f"`{algo}` / `{env}`: no `evaluations.npz` in {len(without)} of its {len(folders)} run "
                    f"folders ({listed}); {consequence}."
                )
            runs[(algo, env)] = sorted(found, key=lambda r: r.run_id)
    return runs, notes


def format_frames(frames: int) -> str:
    """``1500000 -> '1.5M'``, ``20000 -> '20k'``."""
    if frames >= 1_000_000:
        return f"{frames / 1_000_000:g}M"
    return f"{frames / 1_000:g}k" if frames >= 1_000 else str(frames)


class Report:
    """Per-checkpoint values of every run plus the bookkeeping of what is missing."""

    def __init__(
        self,
        runs: dict[tuple[str, str], list[Run]],
        algos: Sequence[str],
        envs: Sequence[str],
        checkpoints: Sequence[int] | None,
    ) -> None:
        self.runs, self.algos, self.envs = runs, list(algos), list(envs)
        self.custom = checkpoints is not None
        self.checkpoints: dict[str, tuple[int, ...]] = {}
        for env in envs:
            if checkpoints is not None:
                self.checkpoints[env] = tuple(sorted(checkpoints))
            elif is_fixture(env):
                self.checkpoints[env] = fixture_checkpoints(env, [r for a in algos for r in runs[(a, env)]])
            else:
                self.checkpoints[env] = default_checkpoints(env)
        self.n_stages = len(next(iter(self.checkpoints.values())))
        self.missing: list[str] = []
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
        out = {}
        for run in self.runs[(algo, env)]:
            value = run.value_at(checkpoint)
            if value is not None:
                out[run.run_id] = value
        return out

    def groups(self) -> dict[str, list[str]]:
        """Table blocks (keys of :data:`GROUP_TITLES`) with their envs, in command-line order."""
        out: dict[str, list[str]] = {}
        for env in self.envs:
            out.setdefault(task_group(env, self.custom), []).append(env)
        return out

    def our_cells(
        self, env: str, checkpoint: int, scale=None, digits: int = 0
    ) -> tuple[list[str], dict[str, float | None], dict[str, bool]]:
        """Our algorithms' cells (mean ± std over runs, † when runs are missing), their means (``None``:
        no value) and whether runs are missing, per algorithm.

        ``scale``: a map applied to each run's value first (Atari: to human-normalised scores).
        """
        cells, means, partial = [], {}, {}
        for algo in self.algos:
            vals = list(self.values(algo, env, checkpoint).values())
            if scale is not None:
                vals = [float(scale(v)) for v in vals]
            means[algo] = float(np.mean(vals)) if vals else None
            n_runs = len(self.runs[(algo, env)])
            partial[algo] = len(vals) < n_runs
            cell = f"{np.mean(vals):.{digits}f} ± {np.std(vals):.{digits}f}" if vals else "missing"
            cells.append(cell + (f" ({len(vals)}/{n_runs} runs) †" if partial[algo] else ""))
        return cells, means, partial

    def atari_tables(self, envs: list[str], checkpoint_index: int) -> list[str]:
        """Two markdown tables: raw scores beside the paper's Random, Human, DER and A-LIX columns, then
        human-normalised scores beside the paper's, with mean and median rows over the games shown."""
        refs = list(PAPER_ATARI_SCORES)
        final = format_frames(ATARI_CHECKPOINTS[-1])
        ours = [f"{a} (ours)" for a in self.algos]
        header = ["Random", "Human", *(f"{r} (paper, {final} frames)" for r in refs), *ours]
        scores = ["| Game | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
        header = [*(f"{r} (paper)" for r in refs), *ours]
        hns = ["| Game | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
        games = [canonical_game(env) for env in envs]
        our_hns: dict[str, list[float | None]] = {a: [] for a in self.algos}
        partial = {a: False for a in self.algos}
        for env, game in zip(envs, games, strict=True):
            checkpoint = self.checkpoints[env][checkpoint_index]
            paper = [PAPER_ATARI_SCORES[r][game] for r in refs]
            raw, _, _ = self.our_cells(env, checkpoint, digits=1)
            scores.append(
                f"| {env} | "
                + " | ".join(f"{v:g}" for v in (*RANDOM_HUMAN_SCORES[game], *paper))
                + " | "
                + " | ".join(raw)
                + " |"
            )
            normalised, means, missing = self.our_cells(
                env, checkpoint, lambda v, e=env: score_ranges.normalise(e, v), digits=3
            )
            for algo in self.algos:
                our_hns[algo].append(means[algo])
                partial[algo] |= missing[algo]
            paper_hns = [f"{float(score_ranges.normalise(env, v)):.3f}" for v in paper]
            hns.append(f"| {env} | " + " | ".join(paper_hns + normalised) + " |")
        paper_stats = [hns_mean_median({g: PAPER_ATARI_SCORES[r][g] for g in games}) for r in refs]
        for i, (row, stat) in enumerate((("Mean", np.mean), ("Median", np.median))):
            cells = [f"{mean_median[i]:.3f}" for mean_median in paper_stats]
            for algo in self.algos:
                values = our_hns[algo]
                cells.append("n/a" if any(v is None for v in values) else f"{stat(values):.3f}")
                cells[-1] += " †" if partial[algo] and cells[-1] != "n/a" else ""
            hns.append(f"| **{row}** | " + " | ".join(cells) + " |")
        return ["Scores:", "", *scores, "", "Human-normalised scores:", "", *hns]

    def task_table(self, envs: list[str], checkpoint_index: int) -> list[str]:
        """Markdown table: rows tasks, columns the references then our algorithms, plus an average row.

        References: the paper's baselines on DMC, the random and scripted policies on the fixtures;
        Atari games get :meth:`atari_tables`.
        """
        if is_atari(envs[0]):
            return self.atari_tables(envs, checkpoint_index)
        fixture = is_fixture(envs[0])
        refs = REFERENCE_POLICIES if fixture else ALGORITHMS
        header = [f"{r} policy" if fixture else f"{r} (paper)" for r in refs]
        header += [f"{a} (ours)" for a in self.algos]
        ckpts = {env: self.checkpoints[env][checkpoint_index] for env in envs}
        lines = ["| Task | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
        ref_means: dict[str, list[float | None]] = {r: [] for r in refs}
        our_means: dict[str, list[float | None]] = {a: [] for a in self.algos}
        partial = {a: False for a in self.algos}
        for env in envs:
            cells = []
            for ref in refs:
                if fixture:
                    entry = FIXTURE_REFERENCES[env][ref]
                else:
                    entry = PAPER_DMC_RESULTS[ref].get(env, {}).get(ckpts[env])
                ref_means[ref].append(None if entry is None else entry[0])
                cells.append("—" if entry is None else f"{entry[0]:.0f} ± {entry[1]:.0f}")
            ours, means, missing = self.our_cells(env, ckpts[env])
            cells += ours
            for algo in self.algos:
                our_means[algo].append(means[algo])
                partial[algo] |= missing[algo]
            lines.append(f"| {env} | " + " | ".join(cells) + " |")
        averages = [
            "n/a" if any(m is None for m in means) else f"{np.mean(means):.2f}"
            for means in [*ref_means.values(), *our_means.values()]
        ]
        marks = [""] * len(refs) + [" †" if partial[a] else "" for a in self.algos]
        averages = [a + m if a != "n/a" else a for a, m in zip(averages, marks, strict=True)]
        lines.append("| **Average score** | " + " | ".join(averages) + " |")
        return lines

    def stage_scores(self, stage: int) -> tuple[dict[str, np.ndarray], dict[str, list[int]], list[str]]:
        """Normalised ``(n_runs, n_tasks)`` matrices per algo at ``stage``, from run ids complete on all envs."""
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
                    [score_ranges.normalise(env, v[i]) for env, v in zip(self.envs, per_env, strict=True)]
                    for i in complete
                ]
            )
            ids[algo] = complete
        return scores, ids, notes

    def frames_label(self, envs: list[str], stage: int) -> str:
        """``3M frames``, or per env (``150 frames on pixel-reach, 300 frames on ...``) when they differ."""
        ckpts = [self.checkpoints[env][stage] for env in envs]
        if len(set(ckpts)) == 1:
            return f"{format_frames(ckpts[0])} frames"
        return ", ".join(f"{format_frames(c)} frames on {env}" for env, c in zip(envs, ckpts, strict=True))

    def stage_label(self, stage: int) -> str:
        """E.g. ``stage 2 (3M frames on medium tasks, 30M frames on hard tasks)``."""
        parts = []
        for group, envs in self.groups().items():
            ckpts = [self.checkpoints[env][stage] for env in envs]
            if len(set(ckpts)) == 1:
                parts.append(f"{format_frames(ckpts[0])} frames on {GROUP_TITLES[group]}")
            else:
                parts += [f"{format_frames(c)} frames on {env}" for env, c in zip(envs, ckpts, strict=True)]
        return f"stage {stage + 1} ({', '.join(parts)})"

    def paper_stages(self) -> bool:
        """Whether the stages are the paper's DMC ones (50% and 100% of the frames of its tasks)."""
        return not self.custom and all(task_group(env, False) in ("medium", "hard") for env in self.envs)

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


def plot_aggregates(
    results: dict[str, dict[str, aggregates.Interval]], path: Path, title: str, xlabel: str
) -> None:
    """One panel per aggregate metric: point estimate and bootstrap CI per algorithm."""
    fig, axes = plt.subplots(
        1, len(aggregates.AGGREGATE_METRICS), figsize=(3.2 * 4, 0.6 * len(results) + 1.6)
    )
    algos = list(results)
    for ax, name in zip(axes, aggregates.AGGREGATE_METRICS, strict=True):
        for y, algo in enumerate(algos):
            iv = results[algo][name]
            ax.plot([iv.low, iv.high], [y, y], linewidth=6, alpha=0.5, color=f"C{y}")
            ax.plot([iv.point], [y], "k|", markersize=14)
        ax.set_yticks(range(len(algos)), algos if ax is axes[0] else [""] * len(algos))
        ax.set_title(name)
        ax.set_xlabel(xlabel)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_profiles(scores: dict[str, np.ndarray], path: Path, title: str, reps: int, xlabel: str) -> None:
    """Score-distribution performance profiles with bootstrap CIs, over [0, 1] or the scores' range."""
    values = np.concatenate([m.ravel() for m in scores.values()])
    taus = np.linspace(min(0.0, float(values.min())), max(1.0, float(values.max())), 101)
    profiles, cis = aggregates.performance_profiles(scores, taus, reps=reps)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for k, algo in enumerate(scores):
        ax.plot(taus, profiles[algo], color=f"C{k}", label=algo)
        ax.fill_between(taus, cis[algo][0], cis[algo][1], color=f"C{k}", alpha=0.2)
    ax.set_xlabel(rf"{xlabel} $\tau$")
    ax.set_ylabel(r"fraction of runs with score $> \tau$")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_learning_curves(report: Report, path: Path) -> None:
    """Mean evaluation return vs frames per task, shaded ± 1 std over the runs covering each frame."""
    n = len(report.envs)
    ncols = min(3, n)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
    for ax, env in zip(axes.flat, report.envs, strict=False):
        for k, algo in enumerate(report.algos):
            env_runs = [r for r in report.runs[(algo, env)] if r.frames.size]
            if not env_runs:
                continue
            grid = np.unique(np.concatenate([r.frames for r in env_runs]))
            curves = np.full((len(env_runs), grid.size), np.nan)
            for i, run in enumerate(env_runs):
                inside = (grid >= run.frames[0]) & (grid <= run.frames[-1])
                curves[i, inside] = np.interp(grid[inside], run.frames, run.returns)
            mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            ax.plot(grid, mean, color=f"C{k}", label=f"{algo} ({len(env_runs)} runs)")
            ax.fill_between(grid, mean - std, mean + std, color=f"C{k}", alpha=0.2)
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


def _check_int(option: str, value: object, bounds: Bounds, what: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not bounds.allows(value):
        raise ValueError(f"{option} {value!r}: must be an int {bounds}{what}")


def _check_names(option: str, names: object, check: Callable[[str], object]) -> None:
    """A non-empty sequence of distinct strings, each passing ``check`` (whose error is prefixed)."""
    if isinstance(names, str) or not isinstance(names, Sequence) or not names:
        raise ValueError(f"{option} {names!r}: must be one or more names")
    for name in names:
        if not isinstance(name, str):
            raise ValueError(f"{option} {name!r}: must be a string")
        try:
            check(name)
        except ValueError as error:
            raise ValueError(f"{option}: {error}") from None
    repeated = sorted({name for name in names if list(names).count(name) > 1})
    if repeated:
        raise ValueError(
            f"{option} {' '.join(names)}: {', '.join(repeated)} given twice; each must be distinct"
        )


def check_inputs(
    log_folder: Path,
    algos: Sequence[str],
    envs: Sequence[str],
    out: Path,
    checkpoints: Sequence[int] | None,
    action_repeat: int | None,
    reps: int,
    seed: int,
) -> None:
    """Raise a one-line ValueError naming the option, its value and what is allowed, for the first bad
    input of :func:`write_report`; reads nothing but the paths' existence."""
    for option, path in (("--log-folder", log_folder), ("--out", out)):
        if not isinstance(path, (str, os.PathLike)):
            raise ValueError(f"{option} {path!r}: must be a path")
    if not Path(log_folder).is_dir():
        raise ValueError(f"--log-folder {log_folder}: no such folder; allowed: {LOG_FOLDERS}")
    if Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {out}: is a file; allowed: a folder (made if missing)")
    _check_names("--algos", algos, check_algo)
    _check_names("--envs", envs, check_env_id)
    try:
        score_ranges.check_supported(list(envs))
    except ValueError as error:
        raise ValueError(f"--envs: {error}") from None
    if checkpoints is not None:
        if isinstance(checkpoints, str) or not isinstance(checkpoints, Sequence) or not checkpoints:
            raise ValueError(f"--checkpoints {checkpoints!r}: must be one or more frame counts")
        for frames in checkpoints:
            _check_int("--checkpoints", frames, POSITIVE, " (frames)")
        if len(set(checkpoints)) < len(checkpoints):
            raise ValueError(f"--checkpoints {' '.join(map(str, checkpoints))}: must be distinct")
    if action_repeat is not None:
        _check_int("--action-repeat", action_repeat, AT_LEAST_1)
    _check_int("--reps", reps, AT_LEAST_1, " (bootstrap resamples)")
    _check_int("--seed", seed, SEED_BOUNDS)


def write_report(
    log_folder: Path,
    algos: Sequence[str],
    envs: Sequence[str],
    out: Path,
    checkpoints: Sequence[int] | None = None,
    action_repeat: int | None = None,
    reps: int = 2000,
    seed: int = 0,
) -> Path:
    """Write ``report.md`` and its PNG plots into ``out``; returns the path of ``report.md``.

    ``action_repeat``: for every env; by default 2 on DMC, 4 on Atari and 1 on the fixtures.
    Bad inputs (:func:`check_inputs`) and unreadable or absent runs raise a ValueError before ``out``
    is made.
    """
    check_inputs(log_folder, algos, envs, out, checkpoints, action_repeat, reps, seed)
    log_folder, out = Path(log_folder), Path(out)
    runs, notes = load_runs(log_folder, algos, envs, action_repeat)
    if not any(runs.values()):
        named = " ".join(envs) if len(envs) <= 3 else f"the {len(envs)} --envs"
        raise ValueError(
            f"--log-folder {log_folder}: no evaluations of {' '.join(algos)} on {named} in it; "
            f"allowed: {LOG_FOLDERS}"
        )
    report = Report(runs, algos, envs, checkpoints)
    out.mkdir(parents=True, exist_ok=True)
    missing = notes + report.missing
    fixtures = [env for env in envs if is_fixture(env)]
    atari = any(is_atari(env) for env in envs)  # then every env is an Atari game (check_supported)
    repeats = sorted({action_repeat_of(env, action_repeat) for env in envs})
    repeat_text = (
        f"{repeats[0]} (action repeat)"
        if len(repeats) == 1
        else f"the action repeat ({DMC_ACTION_REPEAT} on DMC, {FIXTURE_ACTION_REPEAT} on the fixtures)"
    )
    if atari:
        final = format_frames(ATARI_CHECKPOINTS[-1])
        paper_text = (
            "; the paper's columns are table `tab:full_atari_res`: Random, Human, and the final scores "
            f"(100k agent steps = {final} frames, whatever the checkpoint) of DER and A-LIX (10 seeds). "
            "Human-normalised score = (score - random) / (human - random); the paper prints mean / median "
            + ", ".join(f"{a} {m:.3f} / {d:.3f}" for a, (m, d) in PAPER_HNS_MEAN_MEDIAN.items())
            + " over its 26 games (the rows here are over the games shown). "
        )
    elif len(fixtures) < len(envs):
        paper_text = "; paper cells are table `tab:dmc_perf` (10 seeds). "
    else:
        paper_text = ". "
    fixture_text = (
        "Fixture tasks have no paper numbers: their reference columns are the returns of uniform random "
        "actions and of the scripted greedy policy (200 episodes, default env kwargs), and without "
        "`--checkpoints` their checkpoints are 50% and 100% of the longest run's last evaluation. "
        if fixtures
        else ""
    )

    title = "# Atari 100k evaluation report" if atari else "# DMC evaluation report"
    lines = [
        "# Evaluation report" if fixtures else title,
        "",
        f"Runs from `{log_folder}`; frames = agent steps x {repeat_text}. Our cells are mean ± "
        "std (numpy, ddof=0) over runs of each run's mean evaluation return at the last evaluation at or "
        f"before the checkpoint{paper_text}{fixture_text}† marks cells that use "
        "fewer runs than were found (see *Missing / partial runs*); an average is `n/a` when a task has no "
        "value in that column.",
        "",
        "## Per-task returns",
    ]
    for group, group_envs in report.groups().items():
        for stage in range(report.n_stages):
            label = report.frames_label(group_envs, stage)
            title = GROUP_TITLES[group]
            lines += ["", f"### {title[0].upper()}{title[1:]}, {label}", ""]
            lines += report.task_table(group_envs, stage)

    lines += [
        "",
        "## Runs per checkpoint",
        "",
        "| Algorithm | Task | Runs | "
        + " | ".join(f"reaching stage {s + 1}" for s in range(report.n_stages))
        + " |",
    ]
    lines.append("|---" * (3 + report.n_stages) + "|")
    for algo in algos:
        for env in envs:
            counts = [str(len(report.values(algo, env, c))) for c in report.checkpoints[env]]
            lines.append(f"| {algo} | {env} | {len(runs[(algo, env)])} | " + " | ".join(counts) + " |")

    lines += ["", "## Aggregate metrics (rliable)", ""]
    dmc_max, fixture_max = score_ranges.DMC_MAX_RETURN, score_ranges.FIXTURE_EPISODE_LENGTH
    if atari:
        normalisation = "human-normalised score (score - random) / (human - random)"
    elif not fixtures:
        normalisation = f"return / {dmc_max:g}"
    elif len(fixtures) == len(envs):
        normalisation = (
            f"return / {fixture_max} (the fixtures' maximum return: {fixture_max} steps, rewards <= 1)"
        )
    else:
        normalisation = f"return / maximum return ({dmc_max:g} on DMC, {fixture_max} on the fixtures)"
    lines.append(
        f"Normalised score = {normalisation} over all {len(envs)} tasks; 95% stratified-bootstrap CIs "
        f"({reps} resamples). Only run ids with a value on every task enter a stage's aggregates."
    )
    for stage in range(report.n_stages):
        label = report.stage_label(stage)
        scores, ids, stage_notes = report.stage_scores(stage)
        missing += stage_notes
        lines += ["", f"### {label[0].upper()}{label[1:]}", ""]
        if not scores:
            lines.append("No algorithm has a run complete on every task; nothing to aggregate.")
            continue
        results = aggregates.aggregate_intervals(scores, reps=reps, seed=seed)
        lines += ["| Algorithm | Runs | " + " | ".join(aggregates.AGGREGATE_METRICS) + " |"]
        lines.append("|---" * (2 + len(aggregates.AGGREGATE_METRICS)) + "|")
        for algo, res in results.items():
            row = [_interval(res[m]) for m in aggregates.AGGREGATE_METRICS]
            lines.append(f"| {algo} | {len(ids[algo])} | " + " | ".join(row) + " |")
        agg_png, prof_png = f"aggregates_stage{stage + 1}.png", f"performance_profile_stage{stage + 1}.png"
        xlabel = "human-normalised score" if atari else "normalised score"
        plot_aggregates(results, out / agg_png, label, xlabel)
        plot_profiles(scores, out / prof_png, label, reps, xlabel)
        lines += ["", f"![aggregates]({agg_png})", "", f"![performance profile]({prof_png})"]
        pairs = [(x, y) for x in scores for y in scores if x != y]
        if pairs:
            lines += ["", "| X | Y | P(X > Y) [95% CI] | Wilcoxon statistic | Wilcoxon p | Pairs |"]
            lines.append("|---" * 6 + "|")
        for x, y in pairs:
            poi = aggregates.probability_of_improvement(scores[x], scores[y], reps=reps, seed=seed)
            px, py = report.paired(x, y, stage)
            if px.size == 0 or np.all(px == py):
                stat, p = "n/a", "n/a (no non-zero paired difference)"
            else:
                w, pv = aggregates.wilcoxon_test(px[None, :], py[None, :])
                stat, p = f"{w:.1f}", f"{pv:.4g}"
            lines.append(f"| {x} | {y} | {_interval(poi)} | {stat} | {p} | {px.size} |")
        if report.paper_stages():
            lines += [
                "",
                "The paper's Wilcoxon signed-rank test of A-LIX vs DrQ-v2 (its 15 tasks x 5 seeds, paired by "
                f"seed) at this stage: p = {PAPER_WILCOXON_P_VALUES[stage]:g}.",
            ]

    plot_learning_curves(report, out / "learning_curves.png")
    lines += ["", "## Learning curves", "", "![learning curves](learning_curves.png)", ""]
    lines += ["## Missing / partial runs", ""]
    lines += [f"- {m}" for m in missing] if missing else ["None: every run reaches every checkpoint."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _frames(text: str) -> int | float:
    """``1e5`` -> 100000; a fraction stays a float (refused by :func:`check_inputs`)."""
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of frames") from err
    return int(value) if value.is_integer() else value


def main(argv: Sequence[str] | None = None) -> Path:
    """Command-line entry point; returns the written ``report.md``. A bad input exits 2 with one line."""
    parser = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--log-folder", type=Path, required=True)
    parser.add_argument("--algos", nargs="+", required=True)
    parser.add_argument("--envs", nargs="+", default=PAPER_MEDIUM_TASKS + PAPER_HARD_TASKS)
    parser.add_argument("--out", type=Path, default=Path("report"))
    parser.add_argument("--checkpoints", nargs="+", type=_frames, help="frames, e.g. 1e5 2e5 (all envs)")
    parser.add_argument(
        "--action-repeat", type=int, help="for every env (default: 2 on DMC, 4 on Atari, 1 on the fixtures)"
    )
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0)
    try:
        args = parser.parse_args(argv)
        path = write_report(
            args.log_folder,
            args.algos,
            args.envs,
            args.out,
            args.checkpoints,
            args.action_repeat,
            args.reps,
            args.seed,
        )
    except ValueError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    print(path)
    return path


if __name__ == "__main__":
    main()
