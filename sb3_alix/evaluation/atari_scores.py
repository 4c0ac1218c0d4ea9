"""Human-normalised Atari 100k scores (ALGORITHM.md section 6).

``HNS = (score - random) / (human - random)`` with the Random and Human columns of the paper's
appendix table "Full results for the Atari 100k benchmark" (``tab:full_atari_res``), whose last
column, A-LIX's per-game scores over 10 seeds, is kept as reference data (:data:`PAPER_ALIX_SCORES`;
its human-normalised mean is 0.753 and median 0.411 in the paper).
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


def _canonical(game: str) -> str:
    """``"ms-pacman"``, ``"atari100k-ms-pacman"``, ``"MsPacman"`` or ``"Ms Pacman"`` -> ``"MsPacman"``."""
    key = game.removeprefix("atari100k-").replace("-", "").replace("_", "").replace(" ", "").lower()
    for name in RANDOM_HUMAN_SCORES:
        if name.lower() == key:
            return name
    raise ValueError(f"unknown Atari 100k game {game!r}; valid: {list(RANDOM_HUMAN_SCORES)}")


def human_normalized(game: str, score: float) -> float:
    """``(score - random) / (human - random)`` for one game (CamelCase, hyphenated or env id)."""
    random, human = RANDOM_HUMAN_SCORES[_canonical(game)]
    return (score - random) / (human - random)


def human_normalized_scores(scores: Mapping[str, float]) -> dict[str, float]:
    """Per-game human-normalised scores of ``{game: score}``."""
    return {_canonical(game): human_normalized(game, score) for game, score in scores.items()}


def hns_mean_median(scores: Mapping[str, float]) -> tuple[float, float]:
    """Mean and median human-normalised score over the games of ``{game: score}``."""
    if not scores:
        raise ValueError("need at least one game score, got none")
    values = np.array(list(human_normalized_scores(scores).values()))
    return float(values.mean()), float(np.median(values))
