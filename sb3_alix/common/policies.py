"""``ALIXPolicy``: the base of our agents' policies (TD3ALIX's actor-critic, DQNALIX's Q-networks).

It owns what both share: the options they give their :class:`~sb3_alix.extractors.ALIXCnn` encoders
(the architecture, no dual step inside the backward: the agent steps ``S`` in ``train()``), the checks
of their arguments (``encoder_kwargs`` by the encoder's own), the training modes of their networks and
the constructor parameters saved with a model.
"""

from __future__ import annotations

import abc
import operator
from typing import Any, ClassVar

from stable_baselines3.common.policies import BasePolicy

from sb3_alix.checks import check_int, check_kwargs, require
from sb3_alix.compiling import allow_recompiles, inductor_options
from sb3_alix.extractors import ALIXCnn

__all__ = ["ALIXPolicy"]


class ALIXPolicy(BasePolicy):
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
    # encoder arguments the policy sets itself (:meth:`fixed_encoder_options`, and features_dim in any case)
    policy_encoder_arguments: ClassVar[tuple[str, ...]] = (
        "features_dim",
        "projection",
        "dual_step_in_backward",
    )

    @classmethod
    def check_shared_options(
        cls, features_dim: int, hidden_dim: int, encoder_kwargs: dict[str, Any] | None, normalize_images: bool
    ) -> None:
        """The checks of the arguments every policy of ours takes (``encoder_kwargs`` by the encoder's
        :meth:`~sb3_alix.extractors.ALIXCnn.check_options`); before anything is built."""
        check_int("features_dim", features_dim, 1)
        check_int("hidden_dim", hidden_dim, 1)
        require(
            normalize_images is True,
            "normalize_images",
            normalize_images,
            "True (the encoder scales uint8 pixels itself; float observations in [0, 1] are not scaled)",
        )
        require(
            encoder_kwargs is None or isinstance(encoder_kwargs, dict),
            "encoder_kwargs",
            encoder_kwargs,
            "a dict",
        )
        encoder_kwargs = encoder_kwargs or {}
        for name in cls.policy_encoder_arguments:
            require(
                name not in encoder_kwargs,
                f"encoder_kwargs.{name}",
                encoder_kwargs.get(name),
                "left out: the policy sets it (features_dim is the policy's own argument)",
            )
        encoder_kwargs = {"arch": cls.default_arch, **encoder_kwargs}
        fixed = cls.fixed_encoder_options(features_dim)
        check_kwargs(encoder_kwargs, ALIXCnn, ALIXCnn.check_options, "encoder_kwargs", fixed)

    @classmethod
    @abc.abstractmethod
    def fixed_encoder_options(cls, features_dim: int) -> dict[str, Any]:
        """The ``ALIXCnn`` arguments the policy sets itself (its ``policy_encoder_arguments``)."""

    @classmethod
    def encoder_options(cls, encoder_kwargs: dict[str, Any], features_dim: int) -> dict[str, Any]:
        """``ALIXCnn`` kwargs: the architecture's default, ``encoder_kwargs``, then what the policy fixes."""
        return {"arch": cls.default_arch, **encoder_kwargs, **cls.fixed_encoder_options(features_dim)}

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
