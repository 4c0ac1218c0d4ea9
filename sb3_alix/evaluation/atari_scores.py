"""Human-normalised Atari 100k scores and the paper's per-game results (docs/algorithm.md).

``HNS = (score - random) / (human - random)`` with the Random and Human columns of the paper's
appendix table "Full results for the Atari 100k benchmark" (``tab:full_atari_res``, final scores
after 100k agent steps = 400k frames). Two of its algorithm columns are kept as reference data for
the report (:data:`PAPER_ATARI_SCORES`): DER (van Hasselt et al. 2019), the agent A-LIX is built
into, and A-LIX (10 seeds), with the printed human-normalised means and medians
(:data:`PAPER_HNS_MEAN_MEDIAN`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

# game: (random, human), paper appendix table tab:full_atari_res, columns "Random" and "Human".
RANDOM_HUMAN_SCORES: dict[str, tuple[float, float]] = {
    "Alien": (227.80, 7127.70),
    "Amidar": (5.80, 1719.50),
    "Assault": (222.40, 742.00),
    "Asterix": (210.00, 8503.30),
    "BankHeist": (14.20, 753.10),
    "BattleZone": (2360.00, 37187.50),
    "Boxing": (0.10, 12.10),
    "Breakout": (1.70, 30.50),
    "ChopperCommand": (811.00, 7387.80),
    "CrazyClimber": (10780.50, 35829.40),
    "DemonAttack": (152.10, 1971.00),
    "Freeway": (0.00, 29.60),
    "Frostbite": (65.20, 4334.70),
    "Gopher": (257.60, 2412.50),
    "Hero": (1027.00, 30826.40),
    "Jamesbond": (29.00, 302.80),
    "Kangaroo": (52.00, 3035.00),
    "Krull": (1598.00, 2665.50),
    "KungFuMaster": (258.50, 22736.30),
    "MsPacman": (307.30, 6951.60),
    "Pong": (-20.70, 14.60),
    "PrivateEye": (24.90, 69571.30),
    "Qbert": (163.90, 13455.00),
    "RoadRunner": (11.50, 7845.00),
    "Seaquest": (68.40, 42054.70),
    "UpNDown": (533.40, 11693.20),
}

# Same table, column "DER".
PAPER_DER_SCORES: dict[str, float] = {
    "Alien": 739.9,
    "Amidar": 188.6,
    "Assault": 431.2,
    "Asterix": 470.8,
    "BankHeist": 51,
    "BattleZone": 10124.6,
    "Boxing": 0.2,
    "Breakout": 1.9,
    "ChopperCommand": 861.8,
    "CrazyClimber": 16185.3,
    "DemonAttack": 508,
    "Freeway": 27.9,
    "Frostbite": 866.8,
    "Gopher": 349.5,
    "Hero": 6857,
    "Jamesbond": 301.6,
    "Kangaroo": 779.3,
    "Krull": 2851.5,
    "KungFuMaster": 14346.1,
    "MsPacman": 1204.1,
    "Pong": -19.3,
    "PrivateEye": 97.8,
    "Qbert": 1152.9,
    "RoadRunner": 9600,
    "Seaquest": 354.1,
    "UpNDown": 2877.4,
}

# Same table, column "A-LIX (Ours)": final mean score per game over 10 seeds.
PAPER_ALIX_SCORES: dict[str, float] = {
    "Alien": 902,
    "Amidar": 174.27,
    "Assault": 660.53,
    "Asterix": 809.5,
    "BankHeist": 639.4,
    "BattleZone": 14470,
    "Boxing": 21.5,
    "Breakout": 23.52,
    "ChopperCommand": 747,
    "CrazyClimber": 53166,
    "DemonAttack": 888.15,
    "Freeway": 31.04,
    "Frostbite": 1845.7,
    "Gopher": 500.6,
    "Hero": 7185.85,
    "Jamesbond": 341.5,
    "Kangaroo": 6507,
    "Krull": 4884.04,
    "KungFuMaster": 16316,
    "MsPacman": 1258.4,
    "Pong": 6.03,
    "PrivateEye": 100,
    "Qbert": 2974,
    "RoadRunner": 17471,
    "Seaquest": 654.6,
    "UpNDown": 5011.7,
}

PAPER_ALIX_HNS_MEAN = 0.753
PAPER_ALIX_HNS_MEDIAN = 0.411

PAPER_ATARI_SCORES: dict[str, dict[str, float]] = {"DER": PAPER_DER_SCORES, "A-LIX": PAPER_ALIX_SCORES}
"""The paper's final per-game scores, by algorithm (columns of ``tab:full_atari_res``)."""

PAPER_HNS_MEAN_MEDIAN: dict[str, tuple[float, float]] = {
    "DER": (0.285, 0.161),
    "A-LIX": (PAPER_ALIX_HNS_MEAN, PAPER_ALIX_HNS_MEDIAN),
}
"""The table's "Human Norm. Mean" and "Human Norm. Median" rows (over the 26 games), by algorithm."""


def canonical_game(game: str) -> str:
    """``"ms-pacman"``, ``"atari100k-ms-pacman"``, ``"MsPacman"`` or ``"Ms Pacman"`` -> ``"MsPacman"``."""
    key = game.removeprefix("atari100k-").replace("-", "").replace("_", "").replace(" ", "").lower()
    for name in RANDOM_HUMAN_SCORES:
        if name.lower() == key:
            return name
    raise ValueError(f"unknown Atari 100k game {game!r}; valid: {list(RANDOM_HUMAN_SCORES)}")


def human_normalized(game: str, score: float | np.ndarray) -> float | np.ndarray:
    """``(score - random) / (human - random)`` for one game (CamelCase, hyphenated or env id)."""
    random, human = RANDOM_HUMAN_SCORES[canonical_game(game)]
    return (score - random) / (human - random)


def human_normalized_scores(scores: Mapping[str, float]) -> dict[str, float]:
    """Per-game human-normalised scores of ``{game: score}``."""
    return {canonical_game(game): human_normalized(game, score) for game, score in scores.items()}


def hns_mean_median(scores: Mapping[str, float]) -> tuple[float, float]:
    """Mean and median human-normalised score over the games of ``{game: score}``."""
    if not scores:
        raise ValueError("need at least one game score, got none")
    values = np.array(list(human_normalized_scores(scores).values()))
    return float(values.mean()), float(np.median(values))
