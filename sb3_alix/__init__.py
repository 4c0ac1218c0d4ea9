"""sb3-alix: A-LIX (Adaptive Local Signal Mixing) for Stable-Baselines3.

The algorithms, the encoder and the diagnostics callback are importable from the package root, as
sb3-contrib's are::

    from sb3_alix import TD3ALIX, DQNALIX, ALIXCnn, ALIXDiagnosticsCallback, ALIXLoggingCallback

Importing the package registers the env ids (``dmc-*``, ``atari100k-*``, the fixtures) without
importing dm_control, MuJoCo or ale-py, and sets ``MUJOCO_GL=egl`` unless the user chose a renderer
(an empty ``MUJOCO_GL`` counts as unset), so pixel DMC tasks render headless. What A-LIX does and the
numbers each agent uses: docs/algorithm.md.

Modules inside the package import from their defining modules, never from this root.
"""

import os as _os
from collections.abc import MutableMapping as _MutableMapping


def _default_renderer(environ: _MutableMapping[str, str]) -> None:
    """``MUJOCO_GL=egl`` (headless) unless ``environ`` names a renderer; an empty value names none."""
    if not environ.get("MUJOCO_GL"):
        environ["MUJOCO_GL"] = "egl"


_default_renderer(_os.environ)

import sb3_alix.envs  # noqa: E402,F401  (registers the gymnasium ids)
from sb3_alix.callbacks import ALIXDiagnosticsCallback, ALIXLoggingCallback  # noqa: E402
from sb3_alix.dqn_alix import DER, DQNALIX  # noqa: E402
from sb3_alix.extractors import ALIXCnn  # noqa: E402
from sb3_alix.layers import (  # noqa: E402
    ALIX,
    LIX,
    AdaptiveRandomShift,
    AdaptiveShift,
    NDProbe,
    RandomShift,
    lix_shift,
    nd_score,
    regularization,
)
from sb3_alix.recipes import PRESETS  # noqa: E402
from sb3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ALIX",
    "DER",
    "DQNALIX",
    "LIX",
    "PRESETS",
    "TD3ALIX",
    "TD3LIX",
    "ALIXCnn",
    "ALIXDiagnosticsCallback",
    "ALIXLoggingCallback",
    "AdaptiveRandomShift",
    "AdaptiveShift",
    "DrQV2",
    "DrQV2Adaptive",
    "NDProbe",
    "RandomShift",
    "TD3NoAug",
    "lix_shift",
    "nd_score",
    "regularization",
]
