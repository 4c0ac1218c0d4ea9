"""The Atari 100k agent: DER (Rainbow) with an A-LIX encoder (paper section 5.2, appendix table 7)."""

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
