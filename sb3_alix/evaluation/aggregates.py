"""rliable aggregates with stratified-bootstrap confidence intervals, and the paired Wilcoxon test.

Score matrices are ``(n_runs, n_tasks)`` arrays of normalised scores
(:mod:`sb3_alix.evaluation.score_ranges`: DMC return / 1000, Atari human-normalised). The aggregates
follow Agarwal et al. 2021 (``rliable``), as in the paper's appendix A.1; the paired Wilcoxon
signed-rank test is the paper's significance test between A-LIX and DrQ-v2.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics
from scipy import stats

AGGREGATE_METRICS: tuple[str, ...] = ("Median", "IQM", "Mean", "Optimality Gap")


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap confidence interval ``[low, high]``."""

    point: float
    low: float
    high: float


def _check_matrix(name: str, scores: np.ndarray) -> np.ndarray:
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or scores.size == 0:
        raise ValueError(f"{name}: expected a non-empty (n_runs, n_tasks) matrix, got shape {scores.shape}")
    return scores


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """numpy's global generator seeded with ``seed``, then restored: rliable's bootstraps draw their
    resamples from it (``np.random.choice``), not from the ``random_state`` they are given."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _interval_estimates(
    score_dict: Mapping, func: Callable[..., np.ndarray], reps: int, confidence: float, seed: int
) -> tuple[dict, dict]:
    with _seeded(seed):
        return rly.get_interval_estimates(score_dict, func, reps=reps, confidence_interval_size=confidence)


def _aggregate_vector(scores: np.ndarray) -> np.ndarray:
    return np.array(
        [
            metrics.aggregate_median(scores),
            metrics.aggregate_iqm(scores),
            metrics.aggregate_mean(scores),
            metrics.aggregate_optimality_gap(scores),
        ]
    )


def aggregate_intervals(
    score_dict: Mapping[str, np.ndarray], reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> dict[str, dict[str, Interval]]:
    """Median, IQM, mean and optimality gap (threshold 1) of each algorithm with stratified bootstrap CIs."""
    checked = {algo: _check_matrix(algo, s) for algo, s in score_dict.items()}
    points, cis = _interval_estimates(checked, _aggregate_vector, reps, confidence, seed)
    return {
        algo: {
            name: Interval(float(points[algo][i]), float(cis[algo][0, i]), float(cis[algo][1, i]))
            for i, name in enumerate(AGGREGATE_METRICS)
        }
        for algo in checked
    }


def probability_of_improvement(
    scores_x: np.ndarray, scores_y: np.ndarray, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> Interval:
    """P(X > Y): per task, the chance a random run of X beats one of Y (ties count 1/2), averaged over tasks."""
    x, y = _check_matrix("scores_x", scores_x), _check_matrix("scores_y", scores_y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scores_x has {x.shape[1]} tasks but scores_y has {y.shape[1]}")
    points, cis = _interval_estimates(
        {"pair": (x, y)}, metrics.probability_of_improvement, reps, confidence, seed
    )
    low, high = np.ravel(cis["pair"])
    return Interval(float(points["pair"]), float(low), float(high))


def performance_profiles(
    score_dict: Mapping[str, np.ndarray], taus: Sequence[float] | np.ndarray, reps: int = 2000, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Fraction of runs scoring above each ``tau`` (score distribution) with stratified bootstrap CIs.

    Returns ``(profiles, cis)``: ``profiles[algo]`` has shape ``(len(taus),)``, ``cis[algo]`` ``(2, len(taus))``.
    """
    checked = {algo: _check_matrix(algo, s) for algo, s in score_dict.items()}
    with _seeded(seed):
        return rly.create_performance_profile(checked, np.asarray(taus, dtype=np.float64), reps=reps)


def wilcoxon_test(scores_x: np.ndarray, scores_y: np.ndarray) -> tuple[float, float]:
    """Two-sided Wilcoxon signed-rank test of X vs Y, paired by seed (row) and task (column).

    Returns ``(statistic, p_value)``; the statistic is the smaller of the positive/negative rank sums.
    """
    x, y = _check_matrix("scores_x", scores_x), _check_matrix("scores_y", scores_y)
    if x.shape != y.shape:
        raise ValueError(f"paired test needs equal shapes, got {x.shape} and {y.shape}")
    result = stats.wilcoxon(x.ravel(), y.ravel())
    return float(result.statistic), float(result.pvalue)
