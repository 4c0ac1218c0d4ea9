"""The DrQ-v2 actor-critic (Yarats et al. 2021) around one shared ``ALIXCnn`` encoder.

Layout (paper section 5.1, as DrQ-v2): ONE conv encoder trained by the critic loss only; actor and
critic each have their own ``Linear -> LayerNorm -> Tanh`` trunk; the actor reads detached
features; twin Q heads 1024-1024; the critic target is an EMA copy of the critic's trunk and heads
(no target encoder: the TD target encodes ``next_obs`` with the online encoder under ``no_grad``).

The twin Q heads come in two layouts with the same maths: ``"ensemble"`` evaluates both heads as
one batched matmul per layer (:class:`EnsembleLinear`, the released A-LIX code's ``DenseParallel``)
and ``"separate"`` as two ``nn.Linear`` stacks (DrQ-v2's). Every weight is orthogonal with zero bias;
the Q-head layers' gain is ``q_head_init``: ``"relu"`` (``calculate_gain("relu") = sqrt(2)`` on
every Q-head layer, the output layer included: the released code) or ``"linear"`` (gain 1:
DrQ-v2's ``weight_init``). Actor and trunks have gain 1, the convs ``sqrt(2)``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_alix.checks import check_choice
from sb3_alix.common.policies import ALIXPolicy
from sb3_alix.extractors import ALIXCnn, orthogonal_init

Q_HEAD_GAINS = {"relu": nn.init.calculate_gain("relu"), "linear": 1.0}
Q_HEAD_LAYOUTS = ("ensemble", "separate")


def trunk(in_dim: int, features_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, features_dim), nn.LayerNorm(features_dim), nn.Tanh())


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim),
        nn.ReLU(),
        nn.Linear(hidden_dim, hidden_dim),
        nn.ReLU(),
        nn.Linear(hidden_dim, out_dim),
    )


class EnsembleLinear(nn.Module):
    """``members`` Linear layers as one batched matmul: ``(m, B, in) -> baddbmm(b, x, W)``.

    ``weight`` is ``(m, in, out)`` and ``bias`` ``(m, 1, out)`` (the released code's layout). Both
    start at zero (no random draws): :meth:`DrQCritic.init_weights` initialises them.
    """

    def __init__(self, in_features: int, out_features: int, members: int) -> None:
        super().__init__()
        self.in_features, self.out_features, self.members = in_features, out_features, members
        self.weight = nn.Parameter(th.zeros(members, in_features, out_features))
        self.bias = nn.Parameter(th.zeros(members, 1, out_features))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, members={self.members}"


def ensemble_mlp(in_dim: int, hidden_dim: int, out_dim: int, members: int) -> nn.Sequential:
    """:func:`mlp` of ``members`` independent heads evaluated together (:class:`EnsembleLinear`)."""
    return nn.Sequential(
        EnsembleLinear(in_dim, hidden_dim, members),
        nn.ReLU(),
        EnsembleLinear(hidden_dim, hidden_dim, members),
        nn.ReLU(),
        EnsembleLinear(hidden_dim, out_dim, members),
    )


class DrQActor(nn.Module):
    """Deterministic tanh mean; exploration noise (a scheduled std) is added by the caller."""

    def __init__(self, repr_dim: int, action_dim: int, features_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, features_dim)
        self.policy = mlp(features_dim, hidden_dim, action_dim)

    def forward(self, features: th.Tensor) -> th.Tensor:
        return th.tanh(self.policy(self.trunk(features)))


class DrQCritic(nn.Module):
    """Twin Q heads on ``[trunk(features), action]``; ``forward`` returns ``(q1, q2)``, each ``(B, 1)``.

    :param q_heads: ``"separate"`` (attributes ``q1``, ``q2``: two ``nn.Linear`` stacks) or
        ``"ensemble"`` (attribute ``qs``: both heads in one :func:`ensemble_mlp`).
    """

    def __init__(
        self, repr_dim: int, action_dim: int, features_dim: int, hidden_dim: int, q_heads: str = "separate"
    ) -> None:
        super().__init__()
        self.q_heads = q_heads
        self.trunk = trunk(repr_dim, features_dim)
        if q_heads == "ensemble":
            self.qs = ensemble_mlp(features_dim + action_dim, hidden_dim, 1, members=2)
        else:
            self.q1 = mlp(features_dim + action_dim, hidden_dim, 1)
            self.q2 = mlp(features_dim + action_dim, hidden_dim, 1)

    def forward(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        h = th.cat([self.trunk(features), actions], dim=1)
        if self.q_heads == "separate":
            return self.q1(h), self.q2(h)
        qs = self.qs(h.expand(2, *h.shape))
        return qs[0], qs[1]

    def head_layers(self) -> list[nn.Linear | EnsembleLinear]:
        """The Q heads' weight layers (first head first for ``"separate"``)."""
        heads = [self.qs] if self.q_heads == "ensemble" else [self.q1, self.q2]
        return [m for head in heads for m in head if isinstance(m, nn.Linear | EnsembleLinear)]

    @th.no_grad()
    def init_weights(self, q_head_gain: float) -> None:
        """Orthogonal weights (the trunk's gain 1, the Q heads' ``q_head_gain``; each ensemble member
        on its own), zero biases; layer by layer in module order (for gain 1 and separate heads the
        same draws as ``self.apply(orthogonal_init)``)."""
        orthogonal_init(self.trunk[0])
        for layer in self.head_layers():
            for weight in layer.weight if isinstance(layer, EnsembleLinear) else [layer.weight]:
                nn.init.orthogonal_(weight, q_head_gain)
            nn.init.zeros_(layer.bias)


def build_actor_critic(
    repr_dim: int,
    action_dim: int,
    features_dim: int,
    hidden_dim: int,
    q_heads: str = "separate",
    q_head_init: str = "linear",
) -> tuple[DrQActor, DrQCritic, DrQCritic]:
    """DrQ-v2's actor, critic and critic target (a frozen copy of the critic), initialised: actor
    and trunks orthogonal with gain 1, the Q heads with the gain of ``q_head_init`` (see the module
    docstring), zero biases. An agent takes ``q_heads`` / ``q_head_init`` from its preset's recipe
    (:mod:`sb3_alix.recipes`).
    """
    actor = DrQActor(repr_dim, action_dim, features_dim, hidden_dim)
    critic = DrQCritic(repr_dim, action_dim, features_dim, hidden_dim, q_heads)
    critic_target = DrQCritic(repr_dim, action_dim, features_dim, hidden_dim, q_heads)
    actor.apply(orthogonal_init)
    critic.init_weights(Q_HEAD_GAINS[q_head_init])
    critic_target.load_state_dict(critic.state_dict())
    critic_target.requires_grad_(False)
    critic_target.eval()
    return actor, critic, critic_target


def clipped_noisy_action(mean: th.Tensor, std: float, clip: float | None) -> th.Tensor:
    """DrQ-v2's truncated normal sample: ``mean + clamp(std * eps, -clip, clip)``, kept inside
    (-1, 1) with a straight-through gradient (the gradient w.r.t. ``mean`` is the identity).
    """
    noise = th.randn_like(mean) * std
    if clip is not None:
        noise = noise.clamp(-clip, clip)
    action = mean + noise
    bound = 1.0 - 1e-6
    return action - action.detach() + action.clamp(-bound, bound).detach()


class TD3ALIXPolicy(ALIXPolicy):
    """Encoder + DrQ-v2 actor and critic; ``exploration_std`` is set by the algorithm.

    :param features_dim: trunk output size (DrQ-v2: 50; 100 for humanoid).
    :param hidden_dim: width of the actor and Q MLPs (1024).
    :param encoder_kwargs: passed to :class:`~sb3_alix.extractors.ALIXCnn` (``regularizer``,
        ``preset``, ``per_sample``, ``alix_layers``, ``alix_kwargs``, ...).
    :param q_heads: ``"ensemble"`` (both Q heads as one batched layer per depth, the released code's)
        or ``"separate"`` (two ``nn.Linear`` stacks, DrQ-v2's). TD3ALIX passes its preset's.
    :param q_head_init: gain of the Q heads' orthogonal init, ``"relu"`` (sqrt 2, the released code)
        or ``"linear"`` (1, DrQ-v2's original). TD3ALIX passes its preset's.
    """

    actor: DrQActor
    critic: DrQCritic
    critic_target: DrQCritic
    default_arch = "drqv2"
    trained_networks = ("encoder", "actor", "critic")
    compiled_heads = ("actor", "critic", "critic_target")
    constructor_attributes = (*ALIXPolicy.constructor_attributes, "q_heads", "q_head_init")

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        action_space: gym.spaces.Box,
        lr_schedule: Schedule,
        features_dim: int = 50,
        hidden_dim: int = 1024,
        encoder_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        q_heads: str = "separate",
        q_head_init: str = "linear",
    ) -> None:
        self.check_options(features_dim, hidden_dim, encoder_kwargs, normalize_images, q_heads, q_head_init)
        encoder_kwargs = dict(encoder_kwargs or {})
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=ALIXCnn,
            features_extractor_kwargs=self.encoder_options(encoder_kwargs, features_dim),
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=True,
        )
        self.features_dim, self.hidden_dim, self.encoder_kwargs = features_dim, hidden_dim, encoder_kwargs
        self.q_heads, self.q_head_init = q_heads, q_head_init
        self.exploration_std = 1.0
        self._build(lr_schedule)

    @classmethod
    def fixed_encoder_options(cls, features_dim: int) -> dict[str, Any]:
        # the flat conv map: actor and critic each project it with their own trunk
        return {"projection": False, "dual_step_in_backward": False}

    @classmethod
    def check_options(
        cls,
        features_dim: int,
        hidden_dim: int,
        encoder_kwargs: dict[str, Any] | None,
        normalize_images: bool,
        q_heads: str,
        q_head_init: str,
    ) -> None:
        """The constructor's checks (before anything is built)."""
        cls.check_shared_options(features_dim, hidden_dim, encoder_kwargs, normalize_images)
        check_choice("q_heads", q_heads, Q_HEAD_LAYOUTS)
        check_choice("q_head_init", q_head_init, tuple(Q_HEAD_GAINS))

    def _build(self, lr_schedule: Schedule) -> None:
        self.encoder: ALIXCnn = self.make_features_extractor()
        repr_dim, action_dim = self.encoder.features_dim, int(self.action_space.shape[0])
        self.actor, self.critic, self.critic_target = build_actor_critic(
            repr_dim, action_dim, self.features_dim, self.hidden_dim, self.q_heads, self.q_head_init
        )
        lr = lr_schedule(1)
        # S and its Adam state are buffers of the encoder: no network optimizer ever sees them
        self.actor.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr, **self.optimizer_kwargs)
        critic_params = list(self.encoder.parameters()) + list(self.critic.parameters())
        self.critic.optimizer = self.optimizer_class(critic_params, lr=lr, **self.optimizer_kwargs)

    def encode(self, obs: PyTorchObs) -> th.Tensor:
        """Flat conv features of (uint8) observations, scaled by :meth:`ALIXCnn.preprocess`; regularised
        only in training mode."""
        return self.encoder(obs)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        mean = self.actor(self.encode(observation))
        if deterministic:
            return mean
        return clipped_noisy_action(mean, self.exploration_std, clip=None)


CnnPolicy = TD3ALIXPolicy
