"""The algorithm keys of train.py, rl-zoo3, the sweep and the report, and the classes they name."""

from __future__ import annotations

import difflib

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix.dqn_alix import DER, DQNALIX
from sb3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {
    "td3_alix": TD3ALIX,
    "td3_lix": TD3LIX,
    "drqv2": DrQV2,
    "drqv2_adaptive": DrQV2Adaptive,
    "td3_noaug": TD3NoAug,
    "dqn_alix": DQNALIX,
    "der": DER,
}


def check_algo(algo: str) -> type[BaseAlgorithm]:
    """The class of algorithm key ``algo``; an unknown key names the closest ones."""
    if algo in ALGORITHMS:
        return ALGORITHMS[algo]
    close = difflib.get_close_matches(algo, ALGORITHMS, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGORITHMS)}.{hint}")
