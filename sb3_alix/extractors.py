"""``ALIXCnn``: the DrQ-v2 / Atari encoders with A-LIX (or a baseline regulariser) inside.

Drop it into any SB3 policy::

    SAC("CnnPolicy", env, policy_kwargs=dict(features_extractor_class=ALIXCnn))

``S`` adapts during ``learn()`` without any change to the algorithm: the encoder's probe steps it inside
the critic's backward (``dual_step_in_backward``). Our agents build it with that off and call
:meth:`ALIXCnn.dual_step` in their ``train()`` (see :mod:`sb3_alix.layers`).

Observations enter through :meth:`ALIXCnn.preprocess`, the one place pixels are scaled for every
agent of this package: stored ``uint8`` pixels become ``x / 255 - 0.5``. Stock SB3 policies hand
their features extractor observations already divided by 255 (SB3's ``preprocess_obs``); those
floats are only centred.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_alix.checks import BadArgument, check_bool, check_choice, check_int, check_kwargs, require
from sb3_alix.fast_path import PRECISIONS, autocast, memory_format
from sb3_alix.layers import (
    ALIX,
    LIX,
    AdaptiveRandomShift,
    AdaptiveShift,
    NDProbe,
    RandomShift,
    check_pad,
    check_radius,
    device_form_active,
)
from sb3_alix.recipes import recipe

REGULARIZERS = ("alix", "lix", "shift", "adaptive_shift", "none")
ARCHITECTURES = {
    # (stride of each 3x3 conv); 32 channels each: DrQ-v2's encoder (paper section 5.1) and
    # DER's Atari encoder with its strides (section 5.2, appendix table 7)
    "drqv2": (2, 1, 1, 1),
    "atari": (2, 1, 1),
}


def conv_output_hw(size: int, strides: tuple[int, ...]) -> int:
    """Spatial size after the valid 3x3 convs (84 -> 35 for DrQ-v2, 84 -> 37 for Atari)."""
    for stride in strides:
        size = (size - 3) // stride + 1
    return size


class ALIXCnn(BaseFeaturesExtractor):
    """Convolutional encoder with a pixel-RL regulariser, then ``Linear -> LayerNorm -> Tanh``.

    :param observation_space: channel-first image ``Box`` ``(C, H, W)``, e.g. ``(9, 84, 84)``.
    :param features_dim: size of the projection (DrQ-v2: 50; 100 for humanoid).
    :param arch: ``"drqv2"`` (4 convs, strides 2-1-1-1) or ``"atari"`` (3 convs, strides 2-1-1).
    :param regularizer: ``"alix"`` (adaptive S, default), ``"lix"`` (fixed S), ``"shift"`` (DrQ-v2
        random shifts of the image, pad 4), ``"adaptive_shift"`` (random image shifts whose radius
        is tuned by the A-LIX dual objective) or ``"none"``.
    :param alix_layers: ``"all"`` (after every ReLU, one shared S; paper DMC) or ``"last"`` (after
        the final ReLU; paper Atari). Default: the preset's.
    :param preset: the A-LIX numbers and layers of a recipe (:mod:`sb3_alix.recipes`):
        ``"released"`` (the authors' code; DMC default), ``"paper"`` (table 6) or ``"atari"`` (table 7;
        default for ``arch="atari"``).
    :param per_sample: one mixing shift per batch element instead of one per batch (released).
    :param lix_shift: the fixed radius in pixels for ``regularizer="lix"``.
    :param shift_pad: the pad (maximum integer shift) of ``"shift"``; the upper bound of S for
        ``"adaptive_shift"``.
    :param projection: add the ``Linear -> LayerNorm -> Tanh`` trunk; without it the features are
        the flattened conv map (for agents that give actor and critic their own trunks).
    :param normalized_image: the observation space already holds floats in [0, 1].
    :param alix_kwargs: overrides of the preset (``initial_shift``, ``nd_target``, ``lr``, ...).
    :param adaptive_shift: share this ``S`` (an :class:`~sb3_alix.layers.AdaptiveShift`) instead of
        creating one, e.g. in a target network's copy of the encoder, so that both mix with the
        online ``S`` (``regularizer`` ``"alix"`` or ``"adaptive_shift"`` only).
    :param precision: ``"float32"`` (default) or ``"bf16"``: the conv stack under a bfloat16 autocast,
        float32 weights and features (see :mod:`sb3_alix.fast_path`).
    :param channels_last: convolve in channels-last memory format (see :mod:`sb3_alix.fast_path`).
    :param dual_step_in_backward: the probe steps ``S`` inside the backward pass that reaches it (the
        drop-in use in a stock SB3 algorithm, default); ``False``: only :meth:`dual_step` steps it (our
        agents call it in ``train()``, after the critic's backward).
    """

    def __init__(
        self,
        observation_space: gym.Space,
        features_dim: int = 50,
        arch: str = "drqv2",
        regularizer: str = "alix",
        alix_layers: str | None = None,
        preset: str | None = None,
        per_sample: bool = False,
        lix_shift: float = 1.25,
        shift_pad: int = 4,
        projection: bool = True,
        normalized_image: bool = False,
        alix_kwargs: dict | None = None,
        adaptive_shift: AdaptiveShift | None = None,
        precision: str = "float32",
        channels_last: bool = False,
        dual_step_in_backward: bool = True,
    ) -> None:
        self.check_options(
            features_dim, arch, regularizer, alix_layers, preset, per_sample, lix_shift, shift_pad,
            projection, normalized_image, alix_kwargs, adaptive_shift, precision, channels_last,
            dual_step_in_backward,
        )  # fmt: skip
        _check_image_space(observation_space, normalized_image, arch)
        numbers = recipe(preset, arch)
        alix_layers = alix_layers or numbers.alix_layers

        n_channels, height, width = observation_space.shape
        strides = ARCHITECTURES[arch]
        out_h, out_w = conv_output_hw(height, strides), conv_output_hw(width, strides)
        conv_dim = 32 * out_h * out_w
        super().__init__(observation_space, features_dim if projection else conv_dim)
        self.arch, self.regularizer = arch, regularizer
        # uint8 pixels can't be NaN/Inf; float images are checked where they enter the network
        self.check_finite = observation_space.dtype != np.uint8

        self.adaptive_shift: AdaptiveShift | None = adaptive_shift
        if adaptive_shift is None and regularizer == "alix":
            self.adaptive_shift = AdaptiveShift(**{**numbers.shift.as_kwargs(), **(alix_kwargs or {})})
        elif adaptive_shift is None and regularizer == "adaptive_shift":
            bound = {"max_shift": float(shift_pad)}
            self.adaptive_shift = AdaptiveShift(
                **{**numbers.shift.as_kwargs(), **bound, **(alix_kwargs or {})}
            )

        layers: list[nn.Module] = []
        if regularizer == "shift":
            layers.append(RandomShift(shift_pad))
        elif regularizer == "adaptive_shift":
            layers.append(AdaptiveRandomShift(self.adaptive_shift))
        in_channels = n_channels
        for i, stride in enumerate(strides):
            layers += [nn.Conv2d(in_channels, 32, 3, stride=stride), nn.ReLU()]
            in_channels = 32
            is_last = i == len(strides) - 1
            if regularizer == "alix" and (alix_layers == "all" or is_last):
                layers.append(ALIX(self.adaptive_shift, per_sample=per_sample))
            elif regularizer == "lix" and (alix_layers == "all" or is_last):
                layers.append(LIX(lix_shift, per_sample=per_sample))
        # ND of the final map's gradient: drives S for the adaptive regularisers, logged for all
        layers.append(NDProbe(self.adaptive_shift if dual_step_in_backward else None))
        self.convs = nn.Sequential(*layers)
        self.conv_output_shape = (32, out_h, out_w)

        self.trunk = (
            nn.Sequential(nn.Linear(conv_dim, features_dim), nn.LayerNorm(features_dim), nn.Tanh())
            if projection
            else nn.Identity()
        )
        self.apply(orthogonal_init)
        self.precision, self.channels_last = precision, channels_last
        self.convs.to(memory_format=memory_format(channels_last))  # after the init: same draws
        self._compiled_stack: Callable[[th.Tensor], th.Tensor] | None = None

    def compile_stack(self, **compile_kwargs: Any) -> None:
        """Compile the conv stack up to the ND probe (convs, ReLUs, regularisers) with
        ``torch.compile(**compile_kwargs)``; the probe stays eager after it (see :mod:`sb3_alix.compiling`).
        The layers are the encoder's own: parameters, ``S`` and the ``state_dict`` are unchanged."""
        self._compiled_stack = th.compile(self._regularised_convs, **compile_kwargs)

    @property
    def mixes_on_host(self) -> bool:
        """Whether the stack holds a mixing layer (LIX, A-LIX, adaptive shifts) that, on a CPU, runs
        as the custom op ``sb3_alix::lix_mix`` with the shift read on the host (unless in a
        :func:`~sb3_alix.layers.device_form` block)."""
        mixes = any(isinstance(m, LIX | AdaptiveRandomShift) for m in self.convs)
        return mixes and not device_form_active()

    def _regularised_convs(self, inputs: th.Tensor) -> th.Tensor:
        """The conv stack without its final ND probe."""
        for layer in self.convs[:-1]:
            inputs = layer(inputs)
        return inputs

    def _conv_stack(self, inputs: th.Tensor) -> th.Tensor:
        if self._compiled_stack is None:
            return self.convs(inputs)
        return self.nd_probe(self._compiled_stack(inputs))

    @property
    def nd_probe(self) -> NDProbe:
        """The probe after the final layer (its ND is logged as ``alix/nd``)."""
        return self.convs[-1]

    def dual_step(self) -> None:
        """One Adam step of ``S`` on the ND the last backward pass measured (eq. 3); nothing without an
        adaptive ``S``, without a measured pass since the last step, or inside :meth:`dual_steps_paused`."""
        nd = self.nd_probe.take_last_nd()
        if self.adaptive_shift is not None and nd is not None and not self.nd_probe.steps_paused:
            self.adaptive_shift.dual_step(nd)

    @contextlib.contextmanager
    def dual_steps_paused(self) -> Iterator[None]:
        """Backward passes and :meth:`dual_step` inside this block leave ``S`` as it is (ND is still
        measured): for measurements that back-propagate through a training encoder."""
        previous, self.nd_probe.steps_paused = self.nd_probe.steps_paused, True
        try:
            yield
        finally:
            self.nd_probe.steps_paused = previous

    @staticmethod
    def check_options(
        features_dim: int,
        arch: str,
        regularizer: str,
        alix_layers: str | None,
        preset: str | None,
        per_sample: bool,
        lix_shift: float,
        shift_pad: int,
        projection: bool,
        normalized_image: bool,
        alix_kwargs: dict | None,
        adaptive_shift: AdaptiveShift | None,
        precision: str,
        channels_last: bool,
        dual_step_in_backward: bool,
    ) -> None:
        """The constructor's checks of its options (before anything is built; a front end calls them
        on kwargs with :func:`~sb3_alix.checks.check_kwargs`)."""
        check_int("features_dim", features_dim, 1)
        check_choice("arch", arch, ARCHITECTURES)
        check_choice("regularizer", regularizer, REGULARIZERS)
        check_choice("alix_layers", alix_layers, ("all", "last"), none=True)
        numbers = recipe(preset, arch)
        check_bool("per_sample", per_sample)
        check_bool("projection", projection)
        check_bool("normalized_image", normalized_image)
        check_bool("channels_last", channels_last)
        check_bool("dual_step_in_backward", dual_step_in_backward)
        check_radius("lix_shift", lix_shift)
        check_pad("shift_pad", shift_pad)
        check_choice("precision", precision, PRECISIONS)
        adaptive = regularizer in ("alix", "adaptive_shift")
        require(
            adaptive_shift is None or (isinstance(adaptive_shift, AdaptiveShift) and adaptive),
            "adaptive_shift",
            adaptive_shift,
            "None, or an AdaptiveShift to share with regularizer 'alix' or 'adaptive_shift'",
        )
        if alix_kwargs is not None:
            bound = {"max_shift": float(shift_pad)} if regularizer == "adaptive_shift" else {}
            shift_kwargs = {**numbers.shift.as_kwargs(), **bound, **alix_kwargs}
            check_kwargs(shift_kwargs, AdaptiveShift, AdaptiveShift.check_options, "alix_kwargs")

    def preprocess(self, observations: th.Tensor) -> th.Tensor:
        """Observations -> the input of :attr:`convs`: ``uint8`` pixels (as replay buffers store them
        and as this package's agents pass them) are scaled, ``x / 255``; floats are taken as already
        in [0, 1] (SB3 policies divide before calling their features extractor); then ``- 0.5``.
        Pixels are cast once, straight into the conv stack's dtype (bfloat16 with ``precision="bf16"``)
        and memory format, and scaled in place.
        """
        layout = memory_format(self.channels_last)
        if observations.dtype == th.uint8:
            dtype = th.bfloat16 if self.precision == "bf16" else th.float32
            return observations.to(dtype=dtype, memory_format=layout).div_(255.0).sub_(0.5)
        if self.check_finite and not th.isfinite(observations).all():
            bad = (~th.isfinite(observations)).flatten(1).any(1).nonzero().flatten().tolist()
            raise ValueError(f"non-finite values (NaN/Inf) in the observations of batch rows {bad[:10]}")
        return (observations - 0.5).contiguous(memory_format=layout)

    def feature_maps(self, observations: th.Tensor) -> th.Tensor:
        """The final (regularised) conv map ``(B, 32, h, w)`` of observations (see :meth:`preprocess`),
        float32 in contiguous format whatever the fast path."""
        inputs = self.preprocess(observations)
        if self.precision == "float32" and not self.channels_last:
            return self._conv_stack(inputs)
        with autocast(inputs.device, self.precision):
            maps = self._conv_stack(inputs)
        return maps.to(dtype=th.float32, memory_format=th.contiguous_format)

    def project(self, feature_maps: th.Tensor) -> th.Tensor:
        """The encoder's output from its final conv map: the trunk on the flattened map (or the
        flattened map itself with ``projection=False``)."""
        return self.trunk(feature_maps.flatten(1))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.project(self.feature_maps(observations))


def _check_image_space(space: gym.Space, normalized_image: bool, arch: str) -> None:
    expected = (
        "a channel-first image Box (C, H, W) of uint8 in [0, 255], e.g. (9, 84, 84) for 3 stacked RGB frames"
    )
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 3:
        raise BadArgument("observation_space", space, expected)
    if not is_image_space(space, check_channels=False, normalized_image=normalized_image):
        raise BadArgument("observation_space", space, f"{expected} (or floats with normalized_image=True)")
    _, height, width = space.shape
    strides = ARCHITECTURES[arch]
    if min(conv_output_hw(height, strides), conv_output_hw(width, strides)) < 1:
        if space.shape[-1] < min(space.shape[:2]):  # e.g. (84, 84, 9)
            raise BadArgument(
                "observation_space",
                space,
                f"{expected}; this one looks channel-last (SB3's VecTransposeImage puts channels first)",
            )
        raise BadArgument(
            "observation_space",
            space,
            f"{expected} of at least 15x15 ({height}x{width} is too small for the {arch!r} encoder)",
        )


def orthogonal_init(module: nn.Module) -> None:
    """DrQ-v2 initialisation: orthogonal weights (ReLU gain for convs), zero biases."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Conv2d):
        nn.init.orthogonal_(module.weight, nn.init.calculate_gain("relu"))
        nn.init.zeros_(module.bias)
