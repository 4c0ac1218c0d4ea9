"""The paper's published DeepMind Control results (appendix "Detailed Results", table ``tab:dmc_perf``).

``tab:dmc_perf`` ("Full results for the DeepMind Control Suite benchmark", 10 seeds, 10 evaluation
episodes per checkpoint) gives per-task mean ± std returns of SAC, CURL, DrQ, DrQ-v2 and A-LIX on the
12 *medium* tasks at 1.5M and 3.0M frames and on the 3 *hard* humanoid tasks at 15M and 30M frames,
plus an "Average score" row per block (the per-task entries are printed rounded to integers, so the
report's averages recomputed from them match those rows to within 0.5). The appendix's Wilcoxon
signed-rank p-values of A-LIX vs DrQ-v2 (15 tasks x 5 seeds) are :data:`PAPER_WILCOXON_P_VALUES`.
Checkpoints are in environment frames (agent steps x action repeat 2). Task names are this package's
env ids; the rows cover :data:`~sb3_alix.envs.registration.PAPER_MEDIUM_TASKS` and
:data:`~sb3_alix.envs.registration.PAPER_HARD_TASKS`.
"""

from __future__ import annotations

ALGORITHMS: tuple[str, ...] = ("SAC", "CURL", "DrQ", "DrQ-v2", "A-LIX")

MEDIUM_CHECKPOINTS: tuple[int, int] = (1_500_000, 3_000_000)
HARD_CHECKPOINTS: tuple[int, int] = (15_000_000, 30_000_000)

# Rows of tab:dmc_perf: task -> ((mean, std) for SAC, CURL, DrQ, DrQ-v2, A-LIX at the first checkpoint,
# then the same five algorithms at the second checkpoint).
_MEDIUM_ROWS: dict[str, tuple[tuple[float, float], ...]] = {
    "dmc-acrobot-swingup": (
        (8, 9), (6, 5), (24, 27), (256, 47), (270, 99),
        (12, 11), (6, 5), (28, 25), (442, 64), (402, 100),
    ),
    "dmc-cartpole-swingup-sparse": (
        (118, 233), (479, 329), (318, 389), (485, 396), (718, 250),
        (185, 295), (499, 349), (316, 389), (505, 412), (742, 250),
    ),
    "dmc-cheetah-run": (
        (9, 8), (507, 114), (788, 59), (792, 29), (806, 78),
        (7, 8), (590, 95), (835, 45), (873, 60), (864, 78),
    ),
    "dmc-finger-turn-easy": (
        (190, 137), (297, 150), (199, 132), (854, 73), (546, 101),
        (200, 155), (309, 176), (216, 158), (934, 54), (901, 109),
    ),
    "dmc-finger-turn-hard": (
        (79, 73), (174, 106), (100, 63), (491, 182), (587, 109),
        (100, 78), (146, 95), (86, 70), (902, 77), (906, 101),
    ),
    "dmc-hopper-hop": (
        (0, 0), (184, 127), (268, 91), (198, 102), (287, 48),
        (0, 0), (224, 135), (285, 96), (240, 123), (372, 48),
    ),
    "dmc-quadruped-run": (
        (68, 72), (164, 91), (129, 97), (419, 204), (528, 107),
        (63, 45), (175, 104), (130, 59), (523, 271), (759, 107),
    ),
    "dmc-quadruped-walk": (
        (75, 65), (134, 53), (144, 149), (591, 256), (776, 37),
        (48, 32), (168, 49), (142, 67), (920, 36), (900, 37),
    ),
    "dmc-reach-duplo": (
        (1, 1), (8, 10), (8, 12), (220, 7), (212, 3),
        (2, 3), (7, 10), (9, 9), (228, 2), (221, 3),
    ),
    "dmc-reacher-easy": (
        (52, 64), (707, 142), (600, 201), (971, 4), (887, 19),
        (115, 98), (667, 182), (612, 181), (940, 50), (966, 19),
    ),
    "dmc-reacher-hard": (
        (3, 2), (463, 196), (320, 233), (727, 172), (720, 83),
        (10, 23), (678, 350), (397, 273), (935, 49), (855, 83),
    ),
    "dmc-walker-run": (
        (26, 4), (379, 234), (474, 148), (571, 276), (691, 10),
        (25, 3), (447, 224), (547, 143), (616, 297), (756, 10),
    ),
}  # fmt: skip

_HARD_ROWS: dict[str, tuple[tuple[float, float], ...]] = {
    "dmc-humanoid-walk": (
        (7, 3), (5, 3), (3, 2), (243, 162), (476, 79),
        (4, 3), (4, 3), (5, 3), (675, 86), (754, 79),
    ),
    "dmc-humanoid-stand": (
        (5, 3), (6, 3), (4, 3), (167, 159), (519, 94),
        (6, 3), (6, 2), (6, 2), (588, 63), (781, 94),
    ),
    "dmc-humanoid-run": (
        (5, 3), (6, 2), (5, 3), (22, 30), (122, 59),
        (3, 3), (4, 3), (4, 2), (170, 122), (242, 59),
    ),
}  # fmt: skip


def _by_algorithm(
    rows: dict[str, tuple[tuple[float, float], ...]], checkpoints: tuple[int, int]
) -> dict[str, dict[str, dict[int, tuple[float, float]]]]:
    """Turn ``task -> row`` into ``algorithm -> task -> checkpoint -> (mean, std)``."""
    n = len(ALGORITHMS)
    return {
        algo: {
            task: {ckpt: row[c * n + a] for c, ckpt in enumerate(checkpoints)} for task, row in rows.items()
        }
        for a, algo in enumerate(ALGORITHMS)
    }


_medium = _by_algorithm(_MEDIUM_ROWS, MEDIUM_CHECKPOINTS)
_hard = _by_algorithm(_HARD_ROWS, HARD_CHECKPOINTS)

PAPER_DMC_RESULTS: dict[str, dict[str, dict[int, tuple[float, float]]]] = {
    algo: {**_medium[algo], **_hard[algo]} for algo in ALGORITHMS
}
"""``algorithm -> task -> checkpoint (frames) -> (mean, std)`` from ``tab:dmc_perf``."""

PAPER_WILCOXON_P_VALUES: tuple[float, float] = (0.0057, 0.0053)
"""Appendix "Detailed Results": Wilcoxon signed-rank p-values of A-LIX vs DrQ-v2 over the 15 tasks x 5
seeds, paired by seed, at 50% and at 100% of the total frames (the report's stages 1 and 2)."""
