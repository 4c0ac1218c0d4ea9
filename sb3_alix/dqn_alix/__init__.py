"""The Atari 100k agent: DER (Rainbow) with an A-LIX encoder (paper table 7; ALGORITHM.md section 6)."""

from sb3_alix.dqn_alix.dqn_alix import DER, DQNALIX
from sb3_alix.dqn_alix.policies import (
    CnnPolicy,
    DQNALIXPolicy,
    DuelingHead,
    NoisyLinear,
    QHead,
    categorical_projection,
    dueling_combine,
)

__all__ = [
    "DER",
    "DQNALIX",
    "CnnPolicy",
    "DQNALIXPolicy",
    "DuelingHead",
    "NoisyLinear",
    "QHead",
    "categorical_projection",
    "dueling_combine",
]
