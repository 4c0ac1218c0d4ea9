"""sb3-alix: A-LIX (Adaptive Local Signal Mixing) for Stable-Baselines3.

Importing the package sets ``MUJOCO_GL=egl`` as a default (never overriding the user's choice)
before anything imports dm_control or shimmy, so pixel DMC tasks render headless.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import sb3_alix.envs  # noqa: E402,F401  (registers the gymnasium ids)
from sb3_alix.extractors import ALIXCnn  # noqa: E402
from sb3_alix.layers import (  # noqa: E402
    ALIX,
    LIX,
    PRESETS,
    AdaptiveRandomShift,
    AdaptiveShift,
    NDProbe,
    RandomShift,
    dual_updates_paused,
    lix_shift,
    nd_score,
    regularization,
)

__version__ = "0.1.0"

__all__ = [
    "ALIX",
    "LIX",
    "PRESETS",
    "ALIXCnn",
    "AdaptiveRandomShift",
    "AdaptiveShift",
    "NDProbe",
    "RandomShift",
    "dual_updates_paused",
    "lix_shift",
    "nd_score",
    "regularization",
]
