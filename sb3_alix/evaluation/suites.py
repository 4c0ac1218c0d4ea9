"""The suites a report covers, DMC, Atari 100k and the fixtures: what differs between them.

Every env id of a report belongs to one :class:`Suite` (:func:`suite_of`). A suite says how many
frames an agent step is (read from the env's own module), its default checkpoints, the table blocks
of its tasks, its per-task tables (reference columns beside ours) and what the report says about
them. The normalised score of each is :mod:`sb3_alix.evaluation.score_ranges`'.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sb3_alix.envs import fixtures
from sb3_alix.envs.atari import ACTION_REPEAT as ATARI_ACTION_REPEAT
from sb3_alix.envs.registration import (
    ATARI100K_TASKS,
    DMC_ACTION_REPEAT,
    DMC_TASKS,
    EASY_TASKS,
    FIXTURE_TASKS,
    PAPER_HARD_TASKS,
    PAPER_MEDIUM_TASKS,
)
from sb3_alix.evaluation import score_ranges
from sb3_alix.evaluation.atari_scores import (
    PAPER_ATARI_SCORES,
    PAPER_HNS_MEAN_MEDIAN,
    RANDOM_HUMAN_SCORES,
    canonical_game,
)
from sb3_alix.evaluation.reference_dmc import (
    ALGORITHMS,
    HARD_CHECKPOINTS,
    MEDIUM_CHECKPOINTS,
    PAPER_DMC_RESULTS,
    PAPER_WILCOXON_P_VALUES,
)

EASY_CHECKPOINTS = (500_000, 1_000_000)
"""The easy tasks are not in the paper: DrQ-v2's budget of 1M frames (zoo_configs: 500k agent steps)."""
ATARI_CHECKPOINTS = (100_000 * ATARI_ACTION_REPEAT,)
"""Atari 100k: the paper reports the final scores only, after 100k agent steps."""

Cell = tuple[float, str]
"""A reference's value at one task and checkpoint, and its table cell."""


def format_frames(frames: int) -> str:
    """``1500000 -> '1.5M'``, ``20000 -> '20k'``."""
    if frames >= 1_000_000:
        return f"{frames / 1_000_000:g}M"
    return f"{frames / 1_000:g}k" if frames >= 1_000 else str(frames)


@dataclass(frozen=True)
class Reference:
    """A reference column: its header and its cell at ``(env, checkpoint frames)`` (None: no entry, ``—``)."""

    header: str
    cell: Callable[[str, int], Cell | None]


@dataclass(frozen=True)
class Table:
    """A per-task table: rows the tasks, columns the references then our algorithms' mean ± std over runs
    (``digits`` decimals, of normalised scores if ``normalised``), then one row per ``summaries`` entry
    (name, statistic over the tasks; ``n/a`` where a task has no value), ``title`` above it."""

    references: tuple[Reference, ...]
    digits: int = 0
    normalised: bool = False
    title: str = ""
    rows: str = "Task"
    summaries: tuple[tuple[str, Callable[[list[float]], float]], ...] = (("**Average score**", np.mean),)
    summary_digits: int = 2


@dataclass(frozen=True)
class Suite:
    """What the report does differently for the envs of one suite.

    ``block(env, custom)``: the title of the env's table block (``custom``: ``--checkpoints`` given);
    ``checkpoints(env, last)``: its default checkpoints, ``last`` the last evaluation of its longest run
    (frames); ``clause`` continues the report's sentence on our cells, ``note`` is a sentence of its own;
    ``stage_note(envs, custom, stage)``: a line below a stage's aggregates, or ``""``.
    """

    name: str
    title: str
    envs: tuple[str, ...]
    action_repeat: Callable[[], int]
    block: Callable[[str, bool], str]
    checkpoints: Callable[[str, int], tuple[int, ...]]
    tables: tuple[Table, ...]
    normalisation: str
    score: str = "normalised score"
    max_return: float | None = None
    clause: str = ""
    note: str = ""
    episode_length: int | None = None
    stage_note: Callable[[Sequence[str], bool, int], str] = lambda envs, custom, stage: ""


def _dmc_block(env: str, custom: bool) -> str:
    if custom:
        return "custom tasks"
    if env in PAPER_HARD_TASKS:
        return "hard tasks"
    if env in PAPER_MEDIUM_TASKS:
        return "medium tasks"
    return "easy tasks" if env in EASY_TASKS else "other DMC tasks"


def _dmc_checkpoints(env: str, last: int) -> tuple[int, ...]:
    if env in PAPER_HARD_TASKS:
        return HARD_CHECKPOINTS
    return EASY_CHECKPOINTS if env in EASY_TASKS else MEDIUM_CHECKPOINTS


def _paper_dmc(algo: str) -> Reference:
    def cell(env: str, checkpoint: int) -> Cell | None:
        entry = PAPER_DMC_RESULTS[algo].get(env, {}).get(checkpoint)
        return None if entry is None else (entry[0], f"{entry[0]:.0f} ± {entry[1]:.0f}")

    return Reference(f"{algo} (paper)", cell)


def _paper_wilcoxon(envs: Sequence[str], custom: bool, stage: int) -> str:
    """The paper's p-value of A-LIX vs DrQ-v2 at ``stage`` when the envs are its tasks at its checkpoints."""
    if custom or not set(envs) <= {*PAPER_MEDIUM_TASKS, *PAPER_HARD_TASKS}:
        return ""
    return (
        "The paper's Wilcoxon signed-rank test of A-LIX vs DrQ-v2 (its 15 tasks x 5 seeds, paired by "
        f"seed) at this stage: p = {PAPER_WILCOXON_P_VALUES[stage]:g}."
    )


DMC = Suite(
    name="DMC",
    title="DMC evaluation report",
    envs=tuple(DMC_TASKS),
    action_repeat=lambda: DMC_ACTION_REPEAT,
    block=_dmc_block,
    checkpoints=_dmc_checkpoints,
    tables=(Table(tuple(_paper_dmc(algo) for algo in ALGORITHMS)),),
    normalisation=f"return / {score_ranges.DMC_MAX_RETURN:g}",
    max_return=score_ranges.DMC_MAX_RETURN,
    clause="paper cells are table `tab:dmc_perf` (10 seeds)",
    stage_note=_paper_wilcoxon,
)


def _atari(header: str, scores: dict[str, float], normalised: bool) -> Reference:
    """A column of per-game scores, raw or human-normalised."""

    def cell(env: str, checkpoint: int) -> Cell:
        score = scores[canonical_game(env)]
        if not normalised:
            return score, f"{score:g}"
        value = float(score_ranges.normalise(env, score))
        return value, f"{value:.3f}"

    return Reference(header, cell)


_final = format_frames(ATARI_CHECKPOINTS[-1])
ATARI = Suite(
    name="Atari",
    title="Atari 100k evaluation report",
    envs=tuple(ATARI100K_TASKS),
    action_repeat=lambda: ATARI_ACTION_REPEAT,
    block=lambda env, custom: "Atari 100k games",
    checkpoints=lambda env, last: ATARI_CHECKPOINTS,
    tables=(
        Table(
            (
                _atari("Random", {game: scores[0] for game, scores in RANDOM_HUMAN_SCORES.items()}, False),
                _atari("Human", {game: scores[1] for game, scores in RANDOM_HUMAN_SCORES.items()}, False),
                *(_atari(f"{a} (paper, {_final} frames)", s, False) for a, s in PAPER_ATARI_SCORES.items()),
            ),
            digits=1,
            title="Scores:",
            rows="Game",
            summaries=(),
        ),
        Table(
            tuple(_atari(f"{algo} (paper)", scores, True) for algo, scores in PAPER_ATARI_SCORES.items()),
            digits=3,
            normalised=True,
            title="Human-normalised scores:",
            rows="Game",
            summaries=(("**Mean**", np.mean), ("**Median**", np.median)),
            summary_digits=3,
        ),
    ),
    normalisation="human-normalised score (score - random) / (human - random)",
    score="human-normalised score",
    clause="the paper's columns are table `tab:full_atari_res`: Random, Human, and the final scores (100k "
    f"agent steps = {_final} frames, whatever the checkpoint) of DER and "
    "A-LIX (10 seeds). Human-normalised score = (score - random) / (human - random); the paper prints "
    "mean / median "
    + ", ".join(f"{a} {m:.3f} / {d:.3f}" for a, (m, d) in PAPER_HNS_MEAN_MEDIAN.items())
    + " over its 26 games (the rows here are over the games shown)",
)


def _fixture_checkpoints(env: str, last: int) -> tuple[int, int]:
    """Fixtures have no paper budget: 50% and 100% of the longest run's last evaluation (frames)."""
    if last <= 0:
        raise ValueError(f"no evaluations of {env} to take its default checkpoints from; pass --checkpoints")
    return max(1, last // 2), last


def _policy(name: str) -> Reference:
    def cell(env: str, checkpoint: int) -> Cell:
        mean, std = fixtures.REFERENCE_RETURNS[env][name]
        return mean, f"{mean:.0f} ± {std:.0f}"

    return Reference(f"{name} policy", cell)


_length = score_ranges.FIXTURE_EPISODE_LENGTH
FIXTURES = Suite(
    name="the fixtures",
    title="Evaluation report",
    envs=tuple(FIXTURE_TASKS),
    action_repeat=lambda: fixtures.ACTION_REPEAT,
    block=lambda env, custom: "fixture tasks",
    checkpoints=_fixture_checkpoints,
    tables=(Table(tuple(_policy(name) for name in next(iter(fixtures.REFERENCE_RETURNS.values())))),),
    normalisation=f"return / {_length} (the fixtures' maximum return: {_length} steps, rewards <= 1)",
    max_return=_length,
    note="Fixture tasks have no paper numbers: their reference columns are the returns of uniform random "
    "actions and of the scripted greedy policy (200 episodes, default env kwargs), and without "
    "`--checkpoints` their checkpoints are 50% and 100% of the longest run's last evaluation.",
    episode_length=_length,
)

SUITES: tuple[Suite, ...] = (DMC, ATARI, FIXTURES)


def suite_of(env: str) -> Suite:
    """The suite of ``env``, one of :data:`SUITES`."""
    for suite in SUITES:
        if env in suite.envs:
            return suite
    raise ValueError(f"{env!r} is in no suite of the report: {', '.join(s.name for s in SUITES)}")
