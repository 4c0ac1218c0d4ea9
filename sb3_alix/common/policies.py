"""``ALIXPolicy``: the base of our agents' policies (TD3ALIX's actor-critic, DQNALIX's Q-networks).

It owns what both share: the options they give their :class:`~sb3_alix.extractors.ALIXCnn` encoders
(the architecture, no dual step inside the backward: the agent steps ``S`` in ``train()``), the checks
of their arguments (``encoder_kwargs`` by the encoder's own), the training modes of their networks and
the constructor parameters saved with a model.
"""

from __future__ import annotations

import operator
from typing import Any, ClassVar

from stable_baselines3.common.policies import BasePolicy

from sb3_alix.arguments import AT_LEAST_1, CheckedArguments, Where, source
from sb3_alix.compiling import allow_recompiles, inductor_options
from sb3_alix.extractors import ALIXCnn

__all__ = ["ALIXPolicy"]


class ALIXPolicy(CheckedArguments, BasePolicy):
    """Base of our policies; a subclass names its encoder architecture, the networks
    :meth:`set_training_mode` switches and the attributes saved as constructor parameters."""

    default_arch: ClassVar[str]
    trained_networks: ClassVar[tuple[str, ...]]
    # the heads the ``compile`` switch compiles (dotted attribute paths)
    compiled_heads: ClassVar[tuple[str, ...]]
    constructor_attributes: ClassVar[tuple[str, ...]] = (
        "features_dim",
        "hidden_dim",
        "encoder_kwargs",
        "normalize_images",
        "optimizer_class",
        "optimizer_kwargs",
    )
    # encoder arguments the policy sets itself
    policy_encoder_arguments: ClassVar[tuple[str, ...]] = (
        "features_dim",
        "projection",
        "dual_step_in_backward",
    )
    argument_ranges = {"features_dim": AT_LEAST_1, "hidden_dim": AT_LEAST_1}

    @classmethod
    def check_combination(cls, arguments: dict[str, Any], where: Where = "", prefix: str = "") -> None:
        encoder_kwargs = arguments.get("encoder_kwargs") or {}
        fixed = [key for key in cls.policy_encoder_arguments if key in encoder_kwargs]
        if fixed:
            path = f"{prefix}encoder_kwargs.{fixed[0]}"
            raise ValueError(
                f"{path} = {encoder_kwargs[fixed[0]]!r}{source(where, path)}: set by the policy "
                f"(use {prefix}features_dim for the features' size)"
            )
        ALIXCnn.check_arguments(encoder_kwargs, where, f"{prefix}encoder_kwargs.")

    def encoder_options(self, encoder_kwargs: dict[str, Any], **fixed: Any) -> dict[str, Any]:
        """``ALIXCnn`` kwargs: the architecture's default, ``encoder_kwargs``, then what the policy fixes."""
        return {"arch": self.default_arch, **encoder_kwargs, **fixed, "dual_step_in_backward": False}

    def compile_networks(self) -> None:
        """``torch.compile`` the :attr:`compiled_heads`, every encoder's conv stack
        (:meth:`ALIXCnn.compile_stack`) that gains from it, its ND score and the dual step of its ``S``
        (:meth:`NDProbe.compile_score`, :meth:`AdaptiveShift.compile_step`), each one static-shape graph
        with the options of :func:`sb3_alix.compiling.inductor_options`; names and ``state_dict`` stay as
        they are. On a CPU a stack that mixes (LIX, A-LIX, adaptive shifts) stays eager: its mixing op needs
        the host, and inductor converts the map's layout around it (measured slower than eager)."""
        allow_recompiles()
        compile_kwargs = {"fullgraph": True, "dynamic": False, "options": inductor_options(self.device)}
        measure_kwargs = {**compile_kwargs, "options": inductor_options(self.device, cuda_graphs=False)}
        for module in self.modules():
            if not isinstance(module, ALIXCnn):
                continue
            if self.device.type == "cuda" or not module.mixes_on_host:
                module.compile_stack(**compile_kwargs)
            module.nd_probe.compile_score(**measure_kwargs)
            if module.adaptive_shift is not None:
                module.adaptive_shift.compile_step(**measure_kwargs)
        for name in self.compiled_heads:
            operator.attrgetter(name)(self).compile(**compile_kwargs)

    def set_training_mode(self, mode: bool) -> None:
        for name in self.trained_networks:
            getattr(self, name).train(mode)
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update({name: getattr(self, name) for name in self.constructor_attributes})
        return data
