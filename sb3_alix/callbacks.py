"""``ALIXDiagnosticsCallback``: the paper's analysis (section 3, appendices B and F) during ``learn()``.

Every ``freq`` calls it measures, on one fixed batch of stored transitions, the quantities of
:mod:`sb3_alix.diagnostics` and records them under ``diagnostics/`` in the SB3 logger (so
TensorBoard gets them); see ``docs/diagnostics.md`` for the keys. It never changes training:
no parameter ``.grad`` is written (gradients are taken with ``torch.autograd.grad`` w.r.t. the
feature map and the input only), ``S`` never moves (:func:`~sb3_alix.layers.dual_updates_paused`),
the global numpy and torch RNG states are restored, and so is every module's train/eval mode.

Algorithm families plug in through a :class:`DiagnosticsAdapter`: TD3ALIX, stock SB3 SAC/TD3 and
DQN whose (critic's / Q-network's) features extractor is an :class:`~sb3_alix.extractors.ALIXCnn`.
"""

from __future__ import annotations

import abc
import contextlib
import time
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_alix.buffers import FrameStackNStepReplayBuffer
from sb3_alix.diagnostics import (
    SelfOverfittingDetector,
    channel_grid,
    discounted_returns,
    encoder_jacobian_frobenius,
    pearson,
    q_stats,
    td_loss_split,
)
from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import dual_updates_paused, nd_score, regularization
from sb3_alix.td3_alix import TD3ALIX
from sb3_alix.td3_alix.policies import clipped_noisy_action

__all__ = [
    "ADAPTERS",
    "ALIXDiagnosticsCallback",
    "ContinuousCriticAdapter",
    "DQNAdapter",
    "DiagnosticsAdapter",
    "SACAdapter",
    "SelfOverfittingWarning",
    "TD3ALIXAdapter",
    "TD3Adapter",
    "adapter_for",
    "candidate_transitions",
    "check_buffer",
    "gather_transitions",
]

IMAGE_EXCLUDE = ("stdout", "log", "json", "csv")


class SelfOverfittingWarning(UserWarning):
    """Pearson(Q, target) stayed high while Pearson(Q, MC) stayed low (section 3.1)."""


# --------------------------------------------------------------------------------------------
# Adapters: where each algorithm family keeps its encoder, Q-values and TD targets
# --------------------------------------------------------------------------------------------
class DiagnosticsAdapter(abc.ABC):
    """How one algorithm family exposes what the diagnostics need. Q-values are computed from the
    encoder's *features* so the callback can take gradients w.r.t. the final feature map."""

    def __init__(self, model: BaseAlgorithm) -> None:
        self.model = model

    @classmethod
    @abc.abstractmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        """Whether this adapter handles ``model``."""

    @property
    @abc.abstractmethod
    def encoder(self) -> ALIXCnn:
        """The encoder trained by the TD loss."""

    @abc.abstractmethod
    def q_values(self, features: th.Tensor, actions: th.Tensor) -> list[th.Tensor]:
        """Q of the stored actions, one ``(B, 1)`` tensor per head (the first is reported)."""

    @abc.abstractmethod
    def td_target(self, batch: ReplayBufferSamples, discounts: th.Tensor | float) -> th.Tensor:
        """The training TD target ``(B, 1)`` (called under ``no_grad``, global RNG forked)."""

    def td_loss(self, qs: list[th.Tensor], target: th.Tensor) -> th.Tensor:
        """The critic loss whose gradient at the feature map is measured (default: sum of MSEs)."""
        return sum(F.mse_loss(q, target) for q in qs)  # type: ignore[return-value]

    def preprocess(self, obs: th.Tensor) -> th.Tensor:
        policy = self.model.policy
        return preprocess_obs(obs, self.model.observation_space, normalize_images=policy.normalize_images)

    def features(self, feature_maps: th.Tensor) -> th.Tensor:
        """The encoder's output from its final conv map (``ALIXCnn.forward`` after ``feature_maps``)."""
        return self.encoder.trunk(feature_maps.flatten(1))


class TD3ALIXAdapter(DiagnosticsAdapter):
    """:class:`~sb3_alix.td3_alix.TD3ALIX` and its variants (one encoder, DrQ-v2 critic)."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        return isinstance(model, TD3ALIX)

    @property
    def encoder(self) -> ALIXCnn:
        return self.model.encoder

    def q_values(self, features: th.Tensor, actions: th.Tensor) -> list[th.Tensor]:
        return list(self.model.critic(features, actions))

    def td_target(self, batch: ReplayBufferSamples, discounts: th.Tensor | float) -> th.Tensor:
        model = self.model
        next_features = model.policy.encode(batch.next_observations)
        mean = model.actor(next_features)
        next_actions = clipped_noisy_action(mean, model.policy.exploration_std, model.std_clip)
        next_q = th.min(*model.critic_target(next_features, next_actions))
        return batch.rewards + (1 - batch.dones) * discounts * next_q


class ContinuousCriticAdapter(DiagnosticsAdapter):
    """Stock SB3 actor-critics whose ``critic.features_extractor`` is an ``ALIXCnn``."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        critic = getattr(model, "critic", None)
        return hasattr(model, "critic_target") and isinstance(
            getattr(critic, "features_extractor", None), ALIXCnn
        )

    @property
    def encoder(self) -> ALIXCnn:
        return self.model.critic.features_extractor

    def q_values(self, features: th.Tensor, actions: th.Tensor) -> list[th.Tensor]:
        h = th.cat([features, actions], dim=1)
        return [q_net(h) for q_net in self.model.critic.q_networks]

    def _bootstrap(self, batch: ReplayBufferSamples, next_actions: th.Tensor) -> th.Tensor:
        next_q = th.cat(self.model.critic_target(batch.next_observations, next_actions), dim=1)
        return th.min(next_q, dim=1, keepdim=True).values


class SACAdapter(ContinuousCriticAdapter):
    """SB3 ``SAC``: soft target with the current entropy coefficient."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        return super().matches(model) and hasattr(model, "log_ent_coef")

    def td_target(self, batch: ReplayBufferSamples, discounts: th.Tensor | float) -> th.Tensor:
        model = self.model
        log_coef = getattr(model, "log_ent_coef", None)
        ent_coef = th.exp(log_coef.detach()) if log_coef is not None else model.ent_coef_tensor
        next_actions, next_log_prob = model.actor.action_log_prob(batch.next_observations)
        next_q = self._bootstrap(batch, next_actions) - ent_coef * next_log_prob.reshape(-1, 1)
        return batch.rewards + (1 - batch.dones) * discounts * next_q

    def td_loss(self, qs: list[th.Tensor], target: th.Tensor) -> th.Tensor:
        return 0.5 * super().td_loss(qs, target)


class TD3Adapter(ContinuousCriticAdapter):
    """SB3 ``TD3``/``DDPG``: target policy smoothing with clipped noise."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        return super().matches(model) and hasattr(model, "actor_target")

    def td_target(self, batch: ReplayBufferSamples, discounts: th.Tensor | float) -> th.Tensor:
        model = self.model
        noise = th.randn_like(batch.actions) * model.target_policy_noise
        noise = noise.clamp(-model.target_noise_clip, model.target_noise_clip)
        next_actions = (model.actor_target(batch.next_observations) + noise).clamp(-1, 1)
        return batch.rewards + (1 - batch.dones) * discounts * self._bootstrap(batch, next_actions)


class DQNAdapter(DiagnosticsAdapter):
    """SB3 ``DQN``-like: ``q_net`` (features extractor ``ALIXCnn``, head ``q_net.q_net``) and
    ``q_net_target``; Huber loss. An algorithm with ``model.encoder`` uses that as the encoder."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        q_net = getattr(model, "q_net", None)
        return hasattr(model, "q_net_target") and isinstance(
            getattr(model, "encoder", getattr(q_net, "features_extractor", None)), ALIXCnn
        )

    @property
    def encoder(self) -> ALIXCnn:
        return getattr(self.model, "encoder", None) or self.model.q_net.features_extractor

    def q_values(self, features: th.Tensor, actions: th.Tensor) -> list[th.Tensor]:
        return [self.model.q_net.q_net(features).gather(1, actions.long())]

    def td_target(self, batch: ReplayBufferSamples, discounts: th.Tensor | float) -> th.Tensor:
        next_q = self.model.q_net_target(batch.next_observations).max(dim=1, keepdim=True).values
        return batch.rewards + (1 - batch.dones) * discounts * next_q

    def td_loss(self, qs: list[th.Tensor], target: th.Tensor) -> th.Tensor:
        return F.smooth_l1_loss(qs[0], target)


ADAPTERS: list[type[DiagnosticsAdapter]] = [TD3ALIXAdapter, TD3Adapter, SACAdapter, DQNAdapter]
"""Tried in order by :func:`adapter_for`; insert a new family's adapter here (or pass it)."""


def adapter_for(model: BaseAlgorithm) -> DiagnosticsAdapter:
    """The first adapter of :data:`ADAPTERS` that matches ``model``."""
    for cls in ADAPTERS:
        if cls.matches(model):
            return cls(model)
    raise ValueError(
        f"no diagnostics adapter for {type(model).__name__}: it needs an ALIXCnn encoder (TD3ALIX, or SAC/"
        f"TD3/DQN with features_extractor_class=ALIXCnn); pass adapter=<DiagnosticsAdapter subclass>"
    )


# --------------------------------------------------------------------------------------------
# Reading the replay buffer without touching its (or numpy's) random state
# --------------------------------------------------------------------------------------------
def candidate_transitions(buffer: ReplayBuffer, gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stored transitions of completed episodes that can be sampled, with their MC returns.

    Returns are rebuilt from the buffer's raw per-step ``rewards`` with ``gamma`` (n-step
    consistent: the same discount the n-step targets use), episodes ending at ``dones | timeouts``.
    :return: ``(slots, env_indices, mc_returns)``.
    """
    size = buffer.buffer_size if buffer.full else buffer.pos
    start = buffer.pos if buffer.full else 0
    order = (np.arange(size) + start) % buffer.buffer_size  # oldest first
    slots, envs, returns = [], [], []
    for env_idx in range(buffer.n_envs):
        mc, valid = discounted_returns(
            buffer.rewards[order, env_idx],
            buffer.dones[order, env_idx],
            buffer.timeouts[order, env_idx],
            gamma,
        )
        if isinstance(buffer, FrameStackNStepReplayBuffer):
            valid &= buffer.sampleable(order, np.full(size, env_idx))
        elif buffer.optimize_memory_usage and size > 0:
            valid[-1] = False  # its next_obs would be the slot being overwritten
        slots.append(order[valid])
        envs.append(np.full(int(valid.sum()), env_idx))
        returns.append(mc[valid])
    return np.concatenate(slots), np.concatenate(envs), np.concatenate(returns)


def check_buffer(buffer: ReplayBuffer) -> None:
    """Raise ``ValueError`` for a buffer the diagnostics cannot read without randomness."""
    if not isinstance(buffer, FrameStackNStepReplayBuffer) and buffer.n_envs != 1:
        raise ValueError(
            f"{type(buffer).__name__} with n_envs={buffer.n_envs}: SB3's buffers pick the env of a sample "
            "at random, so the diagnostics support them with one env only"
        )


@contextlib.contextmanager
def _numpy_rng_preserved() -> Iterator[None]:
    state = np.random.get_state()
    try:
        yield
    finally:
        np.random.set_state(state)


def gather_transitions(
    buffer: ReplayBuffer, slots: np.ndarray, env_indices: np.ndarray, env: Any = None
) -> ReplayBufferSamples:
    """The (n-step) samples of given ``(slot, env)`` pairs, as the buffer's ``sample`` builds them.

    SB3's buffers draw the env of each sample from numpy's global RNG; that state is restored, and
    they are therefore only supported with one env.
    """
    if isinstance(buffer, FrameStackNStepReplayBuffer):
        return buffer._get_samples(slots, env=env, env_indices=env_indices)
    check_buffer(buffer)
    with _numpy_rng_preserved():
        return buffer._get_samples(slots, env=env)


# --------------------------------------------------------------------------------------------
# The callback
# --------------------------------------------------------------------------------------------
class ALIXDiagnosticsCallback(BaseCallback):
    """Log the paper's self-overfitting diagnostics every ``freq`` calls (section 3, apps. B, F).

    :param freq: measure every ``freq`` callback calls (env steps of the vectorised env).
    :param batch_size: size of the fixed batch, chosen once (seeded, uniformly without replacement
        among stored transitions of completed episodes) as soon as the buffer holds that many.
    :param jacobian_batch_size: the Jacobian uses the first this-many samples of the fixed batch
        (128 in appendix F; fewer is cheaper).
    :param jacobian_probes: Hutchinson probes (``None``: exact, only for tiny inputs).
    :param n_image_channels: channels of sample 0 drawn in the feature/gradient map images.
    :param ema_decay: decay of the per-position EMA of the gradient for the accumulated ND.
    :param target_threshold: self-overfitting needs Pearson(Q, target) above this (0.95) ...
    :param mc_threshold: ... and Pearson(Q, MC) below this (0.5) ...
    :param patience: ... for this many consecutive measurements (3).
    :param regularize: measure with the encoder's regulariser active (LIX / shifts, as training
        sees it) instead of off (default: the network's deterministic function).
    :param seed: seeds the batch choice, the Hutchinson probes and the target noise of each call.
    :param adapter: a :class:`DiagnosticsAdapter` subclass (default: :func:`adapter_for`).
    """

    def __init__(
        self,
        freq: int = 5000,
        batch_size: int = 128,
        jacobian_batch_size: int = 128,
        jacobian_probes: int | None = 1,
        n_image_channels: int = 8,
        ema_decay: float = 0.9,
        target_threshold: float = 0.95,
        mc_threshold: float = 0.5,
        patience: int = 3,
        regularize: bool = False,
        seed: int = 0,
        adapter: type[DiagnosticsAdapter] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if freq < 1 or batch_size < 2 or jacobian_batch_size < 1:
            raise ValueError(
                f"need freq >= 1, batch_size >= 2, jacobian_batch_size >= 1; got {freq}, {batch_size}, "
                f"{jacobian_batch_size}"
            )
        if not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {ema_decay}")
        self.freq, self.batch_size, self.jacobian_batch_size = freq, batch_size, jacobian_batch_size
        self.jacobian_probes, self.n_image_channels, self.ema_decay = (
            jacobian_probes,
            n_image_channels,
            ema_decay,
        )
        self.detector = SelfOverfittingDetector(target_threshold, mc_threshold, patience)
        self.regularize, self.seed, self.adapter_class = regularize, seed, adapter
        self.adapter: DiagnosticsAdapter | None = None
        self.batch: ReplayBufferSamples | None = None
        self.batch_mc_returns: np.ndarray | None = None
        self.n_measurements = 0
        self.warned = False
        self._grad_ema: th.Tensor | None = None

    def _init_callback(self) -> None:
        self.adapter = self.adapter_class(self.model) if self.adapter_class else adapter_for(self.model)
        check_buffer(self.model.replay_buffer)

    def _on_step(self) -> bool:
        if self.n_calls % self.freq == 0:
            self.measure()
        return True

    def _select_batch(self) -> bool:
        buffer = self.model.replay_buffer
        slots, envs, returns = candidate_transitions(buffer, self.model.gamma)
        if slots.size < self.batch_size:
            return False
        pick = np.sort(np.random.default_rng(self.seed).choice(slots.size, self.batch_size, replace=False))
        samples = gather_transitions(buffer, slots[pick], envs[pick], env=self.model.get_vec_normalize_env())
        self.batch = ReplayBufferSamples(*(None if t is None else t.clone() for t in samples))
        self.batch_mc_returns = returns[pick]
        return True

    @contextlib.contextmanager
    def _isolated(self) -> Iterator[None]:
        """Eval mode everywhere, regularisers forced, S frozen, global torch RNG forked and seeded."""
        policy = self.model.policy
        modes = [(m, m.training) for m in policy.modules()]
        device = self.model.device
        cuda = [device.index or 0] if device.type == "cuda" else []
        try:
            with th.random.fork_rng(devices=cuda), regularization(policy, self.regularize):
                th.default_generator.manual_seed(self.seed + self.n_measurements)
                if cuda:
                    th.cuda.manual_seed(self.seed + self.n_measurements)
                policy.train(False)
                with dual_updates_paused():
                    yield
        finally:
            for module, mode in modes:
                module.training = mode

    def measure(self) -> dict[str, float] | None:
        """Measure now and record under ``diagnostics/``; ``None`` while the buffer lacks data."""
        if self.batch is None and not self._select_batch():
            return None
        begin = time.perf_counter()
        with self._isolated():
            scalars, images = self._compute()
        self.n_measurements += 1
        flag = self.detector.update(scalars["pearson_q_target"], scalars["pearson_q_mc"])
        scalars["self_overfitting"] = float(flag)
        if flag and not self.warned:
            self.warned = True
            warnings.warn(
                f"possible catastrophic self-overfitting at step {self.num_timesteps}: Pearson(Q, target) > "
                f"{self.detector.target_threshold} while Pearson(Q, MC) < {self.detector.mc_threshold} for "
                f"{self.detector.patience} consecutive measurements (Cetin et al. 2022, section 3.1)",
                SelfOverfittingWarning,
                stacklevel=2,
            )
        scalars["seconds"] = time.perf_counter() - begin
        for key, value in scalars.items():
            self.logger.record(f"diagnostics/{key}", value)
        for key, grid in images.items():
            self.logger.record(f"diagnostics/{key}", Image(grid, "HW"), exclude=IMAGE_EXCLUDE)
        return scalars

    def _compute(self) -> tuple[dict[str, float], dict[str, np.ndarray]]:
        adapter, batch = self.adapter, self.batch
        encoder = adapter.encoder
        discounts = batch.discounts if batch.discounts is not None else self.model.gamma
        with th.no_grad():
            maps = encoder.feature_maps(adapter.preprocess(batch.observations))
            target = adapter.td_target(batch, discounts)
        maps = maps.detach().requires_grad_(True)
        with th.enable_grad():
            qs = adapter.q_values(adapter.features(maps), batch.actions)
            (grad,) = th.autograd.grad(adapter.td_loss(qs, target), maps)
        qs = [q.detach() for q in qs]
        mean_grad = grad.mean(0)
        self._grad_ema = (
            mean_grad
            if self._grad_ema is None
            else self.ema_decay * self._grad_ema + (1 - self.ema_decay) * mean_grad
        )
        scalars: dict[str, float] = {}
        for form in ("released", "paper"):
            scalars[f"nd_instant_{form}"] = nd_score(grad, form).item()
            scalars[f"nd_accumulated_{form}"] = nd_score(self._grad_ema[None], form).item()
        # the paper form divides by the squared centre: meaningless on ReLU maps full of zeros
        scalars["nd_features_released"] = nd_score(maps.detach(), "released").item()
        scalars["pearson_q_target"] = pearson(qs[0], target)
        scalars["pearson_q_mc"] = pearson(qs[0], self.batch_mc_returns)
        zero, nonzero = td_loss_split(th.cat(qs, dim=1), target, batch.rewards)
        scalars["td_loss_zero_reward"], scalars["td_loss_nonzero_reward"] = zero, nonzero
        scalars["q_mean"], scalars["q_std"] = q_stats(qs[0])
        probes = th.Generator(device=self.model.device).manual_seed(self.seed)
        jac_obs = adapter.preprocess(batch.observations[: self.jacobian_batch_size])
        scalars["jacobian_frobenius"] = encoder_jacobian_frobenius(
            encoder.feature_maps, jac_obs, self.jacobian_probes, probes
        )
        images = {
            "feature_maps": channel_grid(maps[0].detach(), self.n_image_channels),
            "gradient_maps": channel_grid(grad[0], self.n_image_channels),
        }
        return scalars, images
