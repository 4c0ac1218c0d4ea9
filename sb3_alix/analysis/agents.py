"""The agents of the offline experiment (paper Table 2) and their SARSA / actor updates.

Every agent is the DrQ-v2 layout of :mod:`sb3_alix.td3_alix.policies` (the paper's offline
experiments follow DrQ-v2, appendix B.1), built by the same
:func:`~sb3_alix.td3_alix.policies.build_actor_critic`: an :class:`~sb3_alix.extractors.ALIXCnn`
encoder trained by the critic loss only, twin Q heads on their own trunk, an EMA critic target
(tau 0.01, no target encoder) and an actor on detached features. What differs is listed in
:data:`AGENTS`. Each agent is a :class:`~sb3_alix.diagnostics.Critic` (``outputs``, ``q_values``,
``td_target``, ``target_values``, ``td_loss``), through which :mod:`sb3_alix.analysis.measurements`
measures it.

Policy evaluation is SARSA (paper section 3.2): the target is
``R_n + gamma^m min(Q1', Q2')(s_{t+m}, a_{t+m})`` with the next action *from the data* (the random
policy's), n-step windows that stop at episode ends (time limits bootstrap). Policy improvement
trains the actor against the frozen critic with DrQ-v2's loss ``-min(Q1, Q2)(s, pi(s) + noise)``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_alix.analysis.dataset import OfflineDataset, nstep_rewards, nstep_windows
from sb3_alix.common.off_policy import bootstrapped_target, polyak_average, summed_mse
from sb3_alix.extractors import ARCHITECTURES, ALIXCnn, conv_output_hw
from sb3_alix.td3_alix.policies import build_actor_critic, clipped_noisy_action

ENCODER_ARCH = "drqv2"
"""The pixel agents' encoder: DrQ-v2's (appendix B.1)."""
MIN_IMAGE_SIZE = next(s for s in itertools.count(1) if conv_output_hw(s, ARCHITECTURES[ENCODER_ARCH]) >= 1)
"""The smallest frame the encoder's convs leave a pixel of."""


class PaperRow(NamedTuple):
    """One row of the paper's Table 2."""

    td_loss: float
    policy_loss: float
    return_mean: float
    return_std: float


@dataclass(frozen=True)
class AgentSpec:
    """:param inputs: ``"pixels"`` (stacked frames) or ``"state"`` (proprioceptive, no encoder).
    :param regularizer: the encoder's (:data:`sb3_alix.extractors.REGULARIZERS`).
    :param encoder: ``"trained"``, ``"frozen_random"`` (its initial weights) or
        ``"frozen_pretrained"`` (the augmented agent's trained encoder of the same seed).
    :param reward_norm: standardise the rewards (``(r - mean) / std`` over the data) first.
    :param n_step: length of the SARSA target's reward window (DrQ-v2: 3).
    :param paper: the Table 2 row, ``None`` where the paper has none.
    """

    label: str
    inputs: str = "pixels"
    regularizer: str = "none"
    encoder: str = "trained"
    reward_norm: bool = False
    n_step: int = 3
    paper: PaperRow | None = None


# Table 2 of the paper (15,000 random transitions, cheetah_run), in its row order; A-LIX and LIX
# are not in it. The frozen pre-trained agent needs the augmented one of the same seed.
AGENTS: dict[str, AgentSpec] = {
    "augmented": AgentSpec("Augmented", regularizer="shift", paper=PaperRow(0.021, -0.99, 86.5, 11.3)),
    "non_augmented": AgentSpec("Non-Augmented", paper=PaperRow(0.002, -1.05, 9.2, 12.1)),
    "alix": AgentSpec("A-LIX", regularizer="alix"),
    "lix": AgentSpec("LIX (fixed S)", regularizer="lix"),
    "proprioceptive": AgentSpec("Proprioceptive", inputs="state", paper=PaperRow(0.012, -1.14, 79.1, 7.7)),
    "frozen_random": AgentSpec(
        "Frozen CNN (random)", encoder="frozen_random", paper=PaperRow(0.023, -0.95, 43.6, 20.2)
    ),
    "frozen_pretrained": AgentSpec(
        "Frozen CNN (pre-trained)", encoder="frozen_pretrained", paper=PaperRow(0.012, -0.99, 77.6, 18.5)
    ),
    "norm_reward": AgentSpec(
        "Non-Augmented (norm r)", reward_norm=True, paper=PaperRow(18.616, 3.86, 38.6, 16.5)
    ),
    "nstep10": AgentSpec(
        "Non-Augmented (10-step returns)", n_step=10, paper=PaperRow(0.003, -1.24, 36.5, 20.3)
    ),
}


class Batch(NamedTuple):
    """A minibatch of n-step windows, with SB3's ``ReplayBufferSamples`` field names."""

    observations: th.Tensor  # uint8 pixels (B, 3k, H, W) or float states (B, d)
    actions: th.Tensor
    rewards: th.Tensor  # (B, 1) n-step discounted sums
    discounts: th.Tensor  # (B, 1) gamma^m
    dones: th.Tensor  # (B, 1) 1 where the window ends in a termination
    next_observations: th.Tensor  # the observation after the window
    next_actions: th.Tensor  # the data's action there (SARSA)


class AgentData:
    """The dataset as one agent trains on it (its inputs, rewards and n-step windows), on ``device``."""

    def __init__(self, data: OfflineDataset, spec: AgentSpec, gamma: float, device: th.device | str) -> None:
        self.pixels = spec.inputs == "pixels"
        rewards = data.rewards.astype(np.float64)
        if spec.reward_norm:
            rewards = (rewards - rewards.mean()) / max(rewards.std(), 1e-8)
        self.rewards = rewards
        self.mc_returns, self.mc_valid = data.mc_returns(gamma, rewards)
        last = nstep_windows(data.episode_ends, spec.n_step)
        reward_sums, discounts = nstep_rewards(rewards, last, gamma)

        def tensor(a: np.ndarray, dtype=th.float32) -> th.Tensor:
            return th.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)

        self.device = device
        self.last = tensor(last, th.long)
        self.actions, self.next_actions = tensor(data.actions), tensor(data.next_actions)
        self.reward_sums, self.discounts = tensor(reward_sums)[:, None], tensor(discounts)[:, None]
        self.dones = tensor(data.terminated)[:, None]
        if self.pixels:
            self.frames = tensor(data.frames, th.uint8)
            self.obs_frames, self.next_obs_frames = (
                tensor(data.obs_frames, th.long),
                tensor(data.next_obs_frames, th.long),
            )
        else:
            self.states, self.next_states = tensor(data.states), tensor(data.next_states)

    def __len__(self) -> int:
        return len(self.last)

    def observations(self, idx: th.Tensor, next_obs: bool = False) -> th.Tensor:
        if not self.pixels:
            return (self.next_states if next_obs else self.states)[idx]
        stacked = self.frames[(self.next_obs_frames if next_obs else self.obs_frames)[idx]]
        return stacked.reshape(len(idx), -1, *stacked.shape[-2:])

    def batch(self, idx: th.Tensor | np.ndarray) -> Batch:
        idx = th.as_tensor(idx, dtype=th.long, device=self.device)
        last = self.last[idx]
        return Batch(
            observations=self.observations(idx),
            actions=self.actions[idx],
            rewards=self.reward_sums[idx],
            discounts=self.discounts[idx],
            dones=self.dones[last],
            next_observations=self.observations(last, next_obs=True),
            next_actions=self.next_actions[last],
        )


class OfflineAgent(nn.Module):
    """Encoder (or none, for states) + DrQ-v2 critic, EMA critic target and actor.

    Built in the same order for every spec, so that under one torch seed all pixel agents start
    from identical networks (appendix B.1).

    :param obs_shape: ``(3k, H, W)`` for pixel agents, ``(d,)`` for the state agent.
    :param pretrained_encoder: a trained encoder whose conv weights ``frozen_pretrained`` copies (its
        regulariser layers, e.g. the augmented agent's random shifts, are not copied).
    :param actor_std: std of the actor's exploration noise inside its loss (clipped at ``std_clip``).
    """

    def __init__(
        self,
        spec: AgentSpec,
        obs_shape: tuple[int, ...],
        action_dim: int,
        lr: float = 1e-4,
        tau: float = 0.01,
        features_dim: int = 50,
        hidden_dim: int = 1024,
        actor_std: float = 0.1,
        std_clip: float = 0.3,
        pretrained_encoder: ALIXCnn | None = None,
    ) -> None:
        super().__init__()
        if (spec.encoder == "frozen_pretrained") != (pretrained_encoder is not None):
            raise ValueError("a pretrained encoder is needed by, and only by, encoder='frozen_pretrained'")
        self.spec, self.tau, self.actor_std, self.std_clip = spec, tau, actor_std, std_clip
        self.encoder: ALIXCnn | None = None
        if spec.inputs == "pixels":
            space = spaces.Box(0, 255, obs_shape, np.uint8)
            self.encoder = ALIXCnn(
                space,
                arch=ENCODER_ARCH,
                projection=False,
                regularizer=spec.regularizer,
                dual_step_in_backward=False,
            )
            if pretrained_encoder is not None:
                convs = [m for m in pretrained_encoder.convs if isinstance(m, nn.Conv2d)]
                mine = [m for m in self.encoder.convs if isinstance(m, nn.Conv2d)]
                for target, source in zip(mine, convs, strict=True):
                    target.load_state_dict(source.state_dict())
            repr_dim = self.encoder.features_dim
        else:
            repr_dim = obs_shape[0]
        # DrQ-v2's critic: two separate heads, gain-1 orthogonal init
        self.actor, self.critic, self.critic_target = build_actor_critic(
            repr_dim, action_dim, features_dim, hidden_dim, q_heads="separate", q_head_init="linear"
        )
        critic_params = list(self.critic.parameters())
        if self.encoder is not None:
            if spec.encoder == "trained":
                critic_params += list(self.encoder.parameters())
            else:
                self.encoder.requires_grad_(False)
        self.critic_optimizer = th.optim.Adam(critic_params, lr=lr)
        self.actor_optimizer = th.optim.Adam(self.actor.parameters(), lr=lr)

    def encode(self, obs: th.Tensor) -> th.Tensor:
        """Flat conv features of uint8 pixels (regularised in training mode only), or the states."""
        return obs if self.encoder is None else self.encoder(obs)

    @property
    def module(self) -> nn.Module:
        """Every network of the agent: the agent itself."""
        return self

    def outputs(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """Each Q head's ``(B, 1)`` values of ``actions`` from :meth:`encode`'s features."""
        return tuple(self.critic(features, actions))

    def q_values(self, outputs: tuple[th.Tensor, ...]) -> list[th.Tensor]:
        """The heads of :meth:`outputs`: they are Q already."""
        return list(outputs)

    @th.no_grad()
    def td_target(self, batch: Batch) -> th.Tensor:
        """The SARSA target ``R + (1 - d) gamma^m min_i Q'_i(s', a')`` with the data's next action;
        ``s'`` is encoded by the online encoder in the current mode (in training, regularised as
        DrQ-v2 and the released A-LIX do)."""
        next_q = th.min(*self.critic_target(self.encode(batch.next_observations), batch.next_actions))
        return bootstrapped_target(batch.rewards, batch.dones, batch.discounts, next_q)

    def target_values(self, target: th.Tensor) -> th.Tensor:
        """:meth:`td_target`'s target: a ``(B, 1)`` value already."""
        return target

    def td_loss(self, outputs: tuple[th.Tensor, ...], target: th.Tensor) -> th.Tensor:
        """DrQ-v2's critic loss: the sum over the heads of the mean squared TD errors."""
        return summed_mse(outputs, target)

    def evaluation_step(self, batch: Batch) -> th.Tensor:
        """One SGD step of policy evaluation, then the EMA of the target; returns the loss (detached)."""
        target = self.td_target(batch)
        loss = self.td_loss(self.outputs(self.encode(batch.observations), batch.actions), target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()  # an A-LIX encoder's NDProbe measures ND here
        if self.encoder is not None:
            self.encoder.dual_step()  # eq. 3: one Adam step of S on that ND
        self.critic_optimizer.step()
        polyak_average(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        return loss.detach()

    def freeze_critic(self) -> None:
        """End of policy evaluation: encoder and critic are fixed from now on."""
        self.critic.requires_grad_(False)
        if self.encoder is not None:
            self.encoder.requires_grad_(False)

    def improvement_step(self, features: th.Tensor) -> th.Tensor:
        """One SGD step of the actor on (precomputed, unregularised) features against the critic."""
        actions = clipped_noisy_action(self.actor(features), self.actor_std, self.std_clip)
        loss = -th.min(*self.critic(features, actions)).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_optimizer.step()
        return loss.detach()

    @th.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic (mean) action for one raw observation (eval mode is the caller's)."""
        device = next(self.actor.parameters()).device
        dtype = th.uint8 if self.encoder is not None else th.float32
        obs_t = th.as_tensor(obs, dtype=dtype, device=device)[None]
        return self.actor(self.encode(obs_t))[0].cpu().numpy()
