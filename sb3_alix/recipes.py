"""The agent recipes: what one A-LIX ``preset`` name stands for, in one place.

A recipe holds the dual variable's numbers (``S`` in pixels; paper eq. 3), which encoder layers mix,
the DMC critic's layout and init, and the n-step tail rule. The encoder reads its numbers and layers
(:class:`~sb3_alix.extractors.ALIXCnn` ``preset``); the agents read the rest once, in ``_setup_model``,
and pass explicit values down (policy: ``q_heads``, ``q_head_init``; replay: ``tail_windows``).

The released code keeps a normalised ``S_n`` in ``[0, 1]`` with radius ``2.5 * S_n``; ``released``
converts its numbers exactly (Adam is invariant to the gradient's scale, so a learning rate ``lr_n`` on
``S_n`` is ``2.5 * lr_n`` on ``S``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from sb3_alix.checks import require

__all__ = ["DEFAULT_PRESET", "PRESETS", "Recipe", "ShiftSettings", "recipe"]


@dataclass(frozen=True)
class ShiftSettings:
    """The arguments of :class:`~sb3_alix.layers.AdaptiveShift`: ``S``'s start, the ND target, its
    Adam's learning rate and betas, and the upper bound of ``S`` (pixels)."""

    initial_shift: float
    nd_target: float
    lr: float
    betas: tuple[float, float] = (0.5, 0.999)
    max_shift: float = 2.5

    def as_kwargs(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Recipe:
    """One preset: ``shift`` (A-LIX numbers), ``alix_layers`` (``"all"``: after every ReLU, ``"last"``:
    the final one), the TD3 critic's ``q_heads`` / ``q_head_init`` (see
    :mod:`sb3_alix.td3_alix.policies`) and ``tail_windows`` (whether an n-step window may start in an
    episode's last ``n - 1`` transitions, :class:`~sb3_alix.buffers.FrameStackNStepReplayBuffer`)."""

    shift: ShiftSettings
    alix_layers: str = "all"
    q_heads: str = "separate"
    q_head_init: str = "linear"
    tail_windows: bool = True


PRESETS: dict[str, Recipe] = {
    # the released DMC code: S_n = 0.5 in [0, 1], radius 2.5 * S_n, Adam lr 2e-3, betas (0.5, 0.999);
    # its critic (both heads as one batched layer, ReLU gain on every Q-head layer) and its replay
    # (no n-step window starts where fewer than n steps of the episode follow)
    "released": Recipe(
        ShiftSettings(initial_shift=1.25, nd_target=0.535, lr=2.5 * 2e-3),
        q_heads="ensemble",
        q_head_init="relu",
        tail_windows=False,
    ),
    # paper table 6 (DMC): S = 1.0 (read as pixels), target 0.635, lr 3e-3, beta1 0.5; DrQ-v2's critic
    "paper": Recipe(ShiftSettings(initial_shift=1.0, nd_target=0.635, lr=3e-3)),
    # paper table 7 (Atari 100k): S = 1.0, target 0.75, lr 1e-4, beta1 0.5, after the final ReLU only
    "atari": Recipe(ShiftSettings(initial_shift=1.0, nd_target=0.75, lr=1e-4), alix_layers="last"),
}
#: The preset of each encoder architecture when none is named.
DEFAULT_PRESET = {"drqv2": "released", "atari": "atari"}


def recipe(preset: str | None, arch: str = "drqv2") -> Recipe:
    """The recipe named ``preset`` (``None``: the default of ``arch``)."""
    name = preset or DEFAULT_PRESET[arch]
    require(name in PRESETS, "preset", name, f"one of {', '.join(map(repr, PRESETS))}")
    return PRESETS[name]
