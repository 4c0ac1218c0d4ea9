"""The DrQ-v2 actor-critic (Yarats et al. 2021) around one shared ``ALIXCnn`` encoder.

Layout (ALGORITHM.md section 5): ONE conv encoder trained by the critic loss only; actor and
critic each have their own ``Linear -> LayerNorm -> Tanh`` trunk; the actor reads detached
features; twin Q heads 1024-1024; the critic target is an EMA copy of the critic's trunk and heads
(no target encoder: the TD target encodes ``next_obs`` with the online encoder under ``no_grad``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_alix.extractors import ALIXCnn, orthogonal_init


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


class DrQActor(nn.Module):
    """Deterministic tanh mean; exploration noise (a scheduled std) is added by the caller."""

    def __init__(self, repr_dim: int, action_dim: int, features_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, features_dim)
        self.policy = mlp(features_dim, hidden_dim, action_dim)

    def forward(self, features: th.Tensor) -> th.Tensor:
        return th.tanh(self.policy(self.trunk(features)))


class DrQCritic(nn.Module):
    """Twin Q heads on ``[trunk(features), action]``."""

    def __init__(self, repr_dim: int, action_dim: int, features_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, features_dim)
        self.q1 = mlp(features_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(features_dim + action_dim, hidden_dim, 1)

    def forward(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        h = th.cat([self.trunk(features), actions], dim=1)
        return self.q1(h), self.q2(h)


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


class TD3ALIXPolicy(BasePolicy):
    """Encoder + DrQ-v2 actor and critic; ``exploration_std`` is set by the algorithm.

    :param features_dim: trunk output size (DrQ-v2: 50; 100 for humanoid).
    :param hidden_dim: width of the actor and Q MLPs (1024).
    :param encoder_kwargs: passed to :class:`~sb3_alix.extractors.ALIXCnn` (``regularizer``,
        ``preset``, ``per_sample``, ``alix_layers``, ``alix_kwargs``, ...).
    """

    actor: DrQActor
    critic: DrQCritic
    critic_target: DrQCritic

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
    ) -> None:
        encoder_kwargs = dict(encoder_kwargs or {})
        if "projection" in encoder_kwargs or "features_dim" in encoder_kwargs:
            raise ValueError(
                "encoder_kwargs may not set projection/features_dim: the trunks do (use features_dim)"
            )
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=ALIXCnn,
            features_extractor_kwargs={**encoder_kwargs, "projection": False},
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=True,
        )
        self.features_dim, self.hidden_dim, self.encoder_kwargs = features_dim, hidden_dim, encoder_kwargs
        self.exploration_std = 1.0
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.encoder: ALIXCnn = self.make_features_extractor()
        repr_dim, action_dim = self.encoder.features_dim, int(self.action_space.shape[0])
        self.actor = DrQActor(repr_dim, action_dim, self.features_dim, self.hidden_dim)
        self.critic = DrQCritic(repr_dim, action_dim, self.features_dim, self.hidden_dim)
        self.critic_target = DrQCritic(repr_dim, action_dim, self.features_dim, self.hidden_dim)
        self.actor.apply(orthogonal_init)
        self.critic.apply(orthogonal_init)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.critic_target.eval()
        lr = lr_schedule(1)
        # S and its Adam state are buffers of the encoder: no network optimizer ever sees them
        self.actor.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr, **self.optimizer_kwargs)
        critic_params = list(self.encoder.parameters()) + list(self.critic.parameters())
        self.critic.optimizer = self.optimizer_class(critic_params, lr=lr, **self.optimizer_kwargs)

    def encode(self, obs: PyTorchObs) -> th.Tensor:
        """Flat conv features of (uint8) observations; regularised only in training mode."""
        return self.extract_features(obs, self.encoder)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        mean = self.actor(self.encode(observation))
        if deterministic:
            return mean
        return clipped_noisy_action(mean, self.exploration_std, clip=None)

    def set_training_mode(self, mode: bool) -> None:
        self.encoder.train(mode)
        self.actor.train(mode)
        self.critic.train(mode)
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            features_dim=self.features_dim,
            hidden_dim=self.hidden_dim,
            encoder_kwargs=self.encoder_kwargs,
            normalize_images=self.normalize_images,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data


CnnPolicy = TD3ALIXPolicy
