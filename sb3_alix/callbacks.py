"""``ALIXDiagnosticsCallback``: the paper's analysis (section 3, appendices B and F) during ``learn()``.

Every ``freq`` calls it measures, on one fixed batch of stored transitions, the quantities of
:class:`sb3_alix.diagnostics.CriticMeasurement` (the same measurement as the offline experiment's)
and records them under ``diagnostics/`` in the SB3 logger (so TensorBoard gets them); see
``docs/diagnostics.md`` for the keys. It never changes training (see ``CriticMeasurement``).

The measured critic is a :class:`~sb3_alix.diagnostics.Critic`: our agents (every
:class:`~sb3_alix.common.off_policy.ALIXOffPolicyAlgorithm`) implement it themselves; stock SB3 /
sb3-contrib algorithms whose critic's / Q-network's features extractor is an
:class:`~sb3_alix.extractors.ALIXCnn` through one :class:`DiagnosticsAdapter` per family, the only
place that knows their internals (:class:`ContinuousCriticAdapter`: SAC, TD3, DDPG, TQC;
:class:`DiscreteQAdapter`: DQN, QR-DQN).

``ALIXLoggingCallback`` logs ``alix/S`` and ``alix/nd`` of those stock algorithms' encoders, as our
agents' ``train()`` does; ``ALIXDiagnosticsCallback`` is one, with the diagnostics on top.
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
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch import nn

from sb3_alix.buffers import FrameStackNStepReplayBuffer
from sb3_alix.common.log_keys import ALIX_PREFIX, record_updates
from sb3_alix.common.off_policy import ALIXOffPolicyAlgorithm, bootstrapped_target, summed_mse
from sb3_alix.diagnostics import Critic, CriticMeasurement, SelfOverfittingDetector, discounted_returns
from sb3_alix.extractors import ALIXCnn

__all__ = [
    "ADAPTERS",
    "ALIXDiagnosticsCallback",
    "ALIXLoggingCallback",
    "ContinuousCriticAdapter",
    "DiagnosticsAdapter",
    "DiscreteQAdapter",
    "SelfOverfittingWarning",
    "candidate_transitions",
    "check_buffer",
    "critic_for",
    "gather_transitions",
]

IMAGE_EXCLUDE = ("stdout", "log", "json", "csv")


class SelfOverfittingWarning(UserWarning):
    """Pearson(Q, target) stayed high while Pearson(Q, MC) stayed low (section 3.1)."""


# --------------------------------------------------------------------------------------------
# Adapters: the Critic of each stock algorithm family
# --------------------------------------------------------------------------------------------
class DiagnosticsAdapter(abc.ABC):
    """One stock algorithm family as a :class:`~sb3_alix.diagnostics.Critic`: its encoder, its
    critic's outputs from the encoder's *features*, its TD target and its training loss, restated
    from the family's ``train()``."""

    def __init__(self, model: BaseAlgorithm) -> None:
        self.model = model

    @classmethod
    @abc.abstractmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        """Whether this adapter handles ``model``."""

    @property
    def module(self) -> nn.Module:
        """Every network of the model (its modes are saved, set and restored around a measurement)."""
        return self.model.policy

    @property
    @abc.abstractmethod
    def encoder(self) -> ALIXCnn:
        """The encoder trained by the TD loss."""

    @abc.abstractmethod
    def outputs(self, features: th.Tensor, actions: th.Tensor) -> Any:
        """The critic's outputs at the stored actions."""

    def q_values(self, outputs: Any) -> list[th.Tensor]:
        """Q of the stored actions, one ``(B, 1)`` tensor per head (default: the outputs are that)."""
        return list(outputs)

    @abc.abstractmethod
    def td_target(self, batch: ReplayBufferSamples) -> Any:
        """The training TD target (called under ``no_grad``, global RNG forked)."""

    def target_values(self, target: Any) -> th.Tensor:
        """The scalar target ``(B, 1)`` (default: the target is that)."""
        return target

    @abc.abstractmethod
    def td_loss(self, outputs: Any, target: Any) -> th.Tensor:
        """The training loss whose gradient at the feature map is measured."""


def _discounts(model: BaseAlgorithm, batch: ReplayBufferSamples) -> th.Tensor | float:
    return batch.discounts if batch.discounts is not None else model.gamma


class ContinuousCriticAdapter(DiagnosticsAdapter):
    """Stock SB3 ``SAC``, ``TD3``, ``DDPG`` and sb3-contrib ``TQC`` whose ``critic.features_extractor``
    is an ``ALIXCnn``: their ``train()``'s target and critic loss restated. SAC and TQC bootstrap the
    soft value with the current entropy coefficient, TD3/DDPG smooth the target policy with clipped
    noise; TQC's critics output quantiles (Q: their mean; target: the sorted next quantiles without
    the top ``top_quantiles_to_drop_per_net`` per net; loss: quantile Huber); SAC's loss is half
    the sum of the heads' MSEs, TD3's the sum."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        critic = getattr(model, "critic", None)
        return hasattr(model, "critic_target") and isinstance(
            getattr(critic, "features_extractor", None), ALIXCnn
        )

    @property
    def encoder(self) -> ALIXCnn:
        return self.model.critic.features_extractor

    @property
    def quantiles(self) -> bool:
        return hasattr(self.model.critic, "quantiles_total")

    @property
    def soft(self) -> bool:
        return hasattr(self.model, "ent_coef_tensor") or hasattr(self.model, "log_ent_coef")

    def outputs(self, features: th.Tensor, actions: th.Tensor) -> Any:
        h = th.cat([features, actions], dim=1)
        heads = [q_net(h) for q_net in self.model.critic.q_networks]
        return th.stack(heads, dim=1) if self.quantiles else heads

    def q_values(self, outputs: Any) -> list[th.Tensor]:
        if self.quantiles:
            return [outputs[:, i].mean(1, keepdim=True) for i in range(outputs.shape[1])]
        return list(outputs)

    def td_target(self, batch: ReplayBufferSamples) -> th.Tensor:
        model, next_obs = self.model, batch.next_observations
        if self.soft:
            log_coef = getattr(model, "log_ent_coef", None)
            ent_coef = th.exp(log_coef.detach()) if log_coef is not None else model.ent_coef_tensor
            next_actions, next_log_prob = model.actor.action_log_prob(next_obs)
        else:
            noise = th.randn_like(batch.actions) * model.target_policy_noise
            noise = noise.clamp(-model.target_noise_clip, model.target_noise_clip)
            next_actions = (model.actor_target(next_obs) + noise).clamp(-1, 1)
        next_q = model.critic_target(next_obs, next_actions)
        if self.quantiles:
            critic = model.critic
            kept = critic.quantiles_total - model.top_quantiles_to_drop_per_net * critic.n_critics
            next_value = th.sort(next_q.reshape(next_q.shape[0], -1)).values[:, :kept]
        else:
            next_value = th.min(th.cat(next_q, dim=1), dim=1, keepdim=True).values
        if self.soft:
            next_value = next_value - ent_coef * next_log_prob.reshape(-1, 1)
        target = bootstrapped_target(batch.rewards, batch.dones, _discounts(model, batch), next_value)
        return target.unsqueeze(1) if self.quantiles else target

    def target_values(self, target: th.Tensor) -> th.Tensor:
        return target.squeeze(1).mean(1, keepdim=True) if self.quantiles else target

    def td_loss(self, outputs: Any, target: th.Tensor) -> th.Tensor:
        if self.quantiles:
            return quantile_huber_loss(outputs, target, sum_over_quantiles=False)
        loss = summed_mse(outputs, target)
        return 0.5 * loss if self.soft else loss


class DiscreteQAdapter(DiagnosticsAdapter):
    """Stock SB3 ``DQN`` (``q_net``: features extractor ``ALIXCnn``, head ``q_net.q_net``; target the
    target net's max; Huber loss) and sb3-contrib ``QR-DQN`` (``quantile_net``, head
    ``quantile_net.quantile_net``; Q the mean of the action's quantiles; target the target net's
    quantiles at its greedy action; quantile Huber loss summed over quantiles)."""

    @classmethod
    def matches(cls, model: BaseAlgorithm) -> bool:
        for name in ("q_net", "quantile_net"):
            net = getattr(model, name, None)
            if hasattr(model, f"{name}_target") and isinstance(
                getattr(net, "features_extractor", None), ALIXCnn
            ):
                return True
        return False

    @property
    def quantiles(self) -> bool:
        return hasattr(self.model, "quantile_net")

    @property
    def net(self) -> nn.Module:
        return self.model.quantile_net if self.quantiles else self.model.q_net

    @property
    def encoder(self) -> ALIXCnn:
        return self.net.features_extractor

    def outputs(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        if not self.quantiles:
            return self.model.q_net.q_net(features).gather(1, actions.long())
        n_quantiles = self.model.n_quantiles
        quantiles = self.net.quantile_net(features).view(-1, n_quantiles, int(self.model.action_space.n))
        index = actions[..., None].long().expand(-1, n_quantiles, 1)
        return quantiles.gather(2, index).squeeze(2)

    def q_values(self, outputs: th.Tensor) -> list[th.Tensor]:
        return [outputs.mean(1, keepdim=True)]

    def td_target(self, batch: ReplayBufferSamples) -> th.Tensor:
        model, next_obs = self.model, batch.next_observations
        if self.quantiles:
            next_quantiles = model.quantile_net_target(next_obs)
            greedy = next_quantiles.mean(1, keepdim=True).argmax(2, keepdim=True)
            next_value = next_quantiles.gather(2, greedy.expand(-1, model.n_quantiles, 1)).squeeze(2)
        else:
            next_value = model.q_net_target(next_obs).max(dim=1).values.reshape(-1, 1)
        return bootstrapped_target(batch.rewards, batch.dones, _discounts(model, batch), next_value)

    def target_values(self, target: th.Tensor) -> th.Tensor:
        return target.mean(1, keepdim=True)

    def td_loss(self, outputs: th.Tensor, target: th.Tensor) -> th.Tensor:
        if self.quantiles:
            return quantile_huber_loss(outputs, target, sum_over_quantiles=True)
        return F.smooth_l1_loss(outputs, target)


ADAPTERS: list[type[DiagnosticsAdapter]] = [ContinuousCriticAdapter, DiscreteQAdapter]
"""Tried in order by :func:`critic_for`; insert a new family's adapter here (or pass it)."""


def critic_for(model: BaseAlgorithm) -> Critic:
    """``model`` itself when it is one of our agents (it is a :class:`~sb3_alix.diagnostics.Critic`),
    else the first adapter of :data:`ADAPTERS` that matches it."""
    if isinstance(model, ALIXOffPolicyAlgorithm):
        return model
    for cls in ADAPTERS:
        if cls.matches(model):
            return cls(model)
    raise ValueError(
        f"no diagnostics critic for {type(model).__name__}: it needs an ALIXCnn encoder (TD3ALIX, DQNALIX, "
        f"or SAC/TD3/DDPG/TQC/DQN/QR-DQN with features_extractor_class=ALIXCnn); pass "
        f"adapter=<DiagnosticsAdapter subclass>"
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
# The callbacks
# --------------------------------------------------------------------------------------------
def _module_path(name: str) -> str:
    """``actor.features_extractor`` -> ``actor``: a module's name as a logger key."""
    return name.removesuffix(".features_extractor").replace(".", "/")


class ALIXLoggingCallback(BaseCallback):
    """Log ``alix/S`` (px) and ``alix/nd`` (mean ND since the last record) of every ``ALIXCnn`` of a
    stock SB3 / sb3-contrib algorithm, as our agents' ``train()`` does.

    The critic's encoder (the one the TD loss trains, the paper's S) logs under
    ``alix/``, every other one under its module path, e.g. ``alix/actor/S`` (SAC/TD3's actor
    extractor). An encoder is recorded at the first step after a backward pass reached its
    ``NDProbe``, so its values land before SB3's next log dump; encoders no backward reaches
    (target networks: no ND, an unchanging S) are never logged. On our agents (``TD3ALIX``,
    ``DQNALIX`` and their variants) it logs nothing: their ``train()`` records these keys itself.

    :param adapter: a :class:`DiagnosticsAdapter` subclass naming the critic's encoder (default:
        :func:`critic_for`).
    """

    def __init__(self, adapter: type[DiagnosticsAdapter] | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.adapter_class = adapter
        self.critic: Critic | None = None
        """The measured critic: our agent itself, or a stock family's adapter."""
        self.encoders: dict[str, ALIXCnn] = {}
        """Key prefix -> every ``ALIXCnn`` of the policy (none on our agents)."""
        self._backward_passes: dict[str, int] = {}

    def _init_callback(self) -> None:
        self.critic = self.adapter_class(self.model) if self.adapter_class else critic_for(self.model)
        records_itself = isinstance(self.model, ALIXOffPolicyAlgorithm)
        modules = [] if records_itself else self.critic.module.named_modules()
        found = [(name, module) for name, module in modules if isinstance(module, ALIXCnn)]
        self.encoders = {
            ALIX_PREFIX if module is self.critic.encoder else f"{ALIX_PREFIX}/{_module_path(name)}": module
            for name, module in found
        }
        self._backward_passes = {prefix: e.nd_probe.backward_passes for prefix, e in self.encoders.items()}

    def _on_step(self) -> bool:
        self.record_alix()
        return True

    def record_alix(self) -> None:
        """Record S and ND of each encoder that had a backward pass since its last record."""
        for prefix, encoder in self.encoders.items():
            passes = encoder.nd_probe.backward_passes
            if passes != self._backward_passes[prefix]:
                self._backward_passes[prefix] = passes
                record_updates(self.logger, encoder, prefix)


class ALIXDiagnosticsCallback(ALIXLoggingCallback):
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
    :param regularize: take the TD loss's gradient (ND, feature/gradient images) through the final
        map with the encoder's regulariser active (LIX / shifts, as training back-propagates through
        it) instead of off; Q-values, targets and the Jacobian are always the deterministic network's.
    :param seed: seeds the batch choice, the Hutchinson probes and the target noise of each call.
    :param adapter: a :class:`DiagnosticsAdapter` subclass (default: :func:`critic_for`).

    It also logs ``alix/S`` and ``alix/nd`` as :class:`ALIXLoggingCallback` does.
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
        super().__init__(adapter, verbose)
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
        self.regularize, self.seed = regularize, seed
        self.measurement: CriticMeasurement | None = None
        self.warned = False

    @property
    def batch(self) -> ReplayBufferSamples | None:
        """The fixed batch (``None`` until the buffer holds enough completed episodes)."""
        return None if self.measurement is None else self.measurement.batch

    @property
    def n_measurements(self) -> int:
        return 0 if self.measurement is None else self.measurement.n_measurements

    def _init_callback(self) -> None:
        super()._init_callback()
        check_buffer(self.model.replay_buffer)

    def _on_step(self) -> bool:
        self.record_alix()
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
        self.measurement = CriticMeasurement(
            ReplayBufferSamples(*(None if t is None else t.clone() for t in samples)),
            returns[pick],
            ema_decay=self.ema_decay,
            jacobian_batch_size=self.jacobian_batch_size,
            jacobian_probes=self.jacobian_probes,
            n_image_channels=self.n_image_channels,
            regularize=self.regularize,
            seed=self.seed,
        )
        return True

    def measure(self) -> dict[str, float] | None:
        """Measure now and record under ``diagnostics/``; ``None`` while the buffer lacks data.

        Scalars go through ``logger.record_mean``: when several measurements fall between two log
        dumps, the dump holds their mean (no measurement is lost); images keep the latest.
        """
        if self.measurement is None and not self._select_batch():
            return None
        begin = time.perf_counter()
        scalars, images = self._compute()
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
            self.logger.record_mean(f"diagnostics/{key}", value)
        for key, grid in images.items():
            self.logger.record(f"diagnostics/{key}", Image(grid, "HW"), exclude=IMAGE_EXCLUDE)
        return scalars

    def _compute(self) -> tuple[dict[str, float], dict[str, np.ndarray]]:
        result = self.measurement.measure(self.critic)
        return dict(result.scalars), result.images
