"""The measurements of the paper's analysis (section 3, appendices B and F), in one place.

:class:`CriticMeasurement` measures one critic on one fixed batch; both the online
:class:`~sb3_alix.callbacks.ALIXDiagnosticsCallback` and the offline experiment
(:mod:`sb3_alix.analysis.offline`) use it, with the same keys (docs/diagnostics.md). It reads the
critic through the small :class:`Critic` interface (our agents, the offline agent and the callback's
adapters of stock SB3 algorithms implement it) and never a replay buffer or a logger. The rest are pure functions:

* :func:`pearson` -- Pearson correlation of Q-values with their TD targets or Monte-Carlo returns
  (section 3.1, fig. "Q-values Pearson correlation"; appendix B for the online runs).
* :func:`discounted_returns` -- discounted Monte-Carlo returns of one env's transition stream.
* :func:`encoder_jacobian_frobenius` -- the encoder's input-Jacobian Frobenius norm (appendix F,
  "Jacobian Analysis"), exact or with Hutchinson's estimator.
* :func:`td_loss_split` -- the squared TD error on zero vs non-zero reward transitions (section 3.1).
* :func:`q_stats` -- mean and standard deviation of Q over a batch.
* :class:`SelfOverfittingDetector` -- Pearson(Q, target) high while Pearson(Q, MC) stays low.
* :func:`channel_grid` -- a few channels of one feature (or gradient) map as one grayscale image.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch as th
from torch import nn

from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import nd_score, regularization

__all__ = [
    "Critic",
    "CriticMeasurement",
    "Measurement",
    "SelfOverfittingDetector",
    "channel_grid",
    "discounted_returns",
    "encoder_jacobian_frobenius",
    "pearson",
    "q_stats",
    "td_loss_split",
]


def pearson(x: np.ndarray | th.Tensor, y: np.ndarray | th.Tensor) -> float:
    """Pearson correlation of two equally long samples (flattened), computed in float64.

    A constant sample (zero variance) has no defined correlation; this returns ``0.0`` for it
    (no linear relationship can be measured), never ``nan`` or a warning. Non-finite entries
    give ``nan``. Raises ``ValueError`` for fewer than 2 pairs or unequal lengths.
    """
    x = _as_float64(x).ravel()
    y = _as_float64(y).ravel()
    if x.shape != y.shape or x.size < 2:
        raise ValueError(f"pearson needs two samples of equal length >= 2, got {x.size} and {y.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        return math.nan
    dx, dy = x - x.mean(), y - y.mean()
    norm = math.sqrt(float(dx @ dx) * float(dy @ dy))
    if norm == 0.0:
        return 0.0
    return float(np.clip((dx @ dy) / norm, -1.0, 1.0))


def discounted_returns(
    rewards: np.ndarray, dones: np.ndarray, truncations: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted Monte-Carlo returns ``G_t = sum_k gamma^k r_{t+k}`` up to each episode's end.

    The arrays hold one env's transitions in time order (oldest first). An episode ends at ``t``
    when ``dones[t]`` or ``truncations[t]`` (SB3 buffers set ``dones`` for both; the timeouts mark
    truncations). A truncated (time-limit) episode counts as completed and is *not* bootstrapped:
    its returns are those of the rewards actually collected, as in the paper's DMC analysis where
    every episode ends at the 1000-step limit. Transitions after the last episode end (an episode
    still running) have no Monte-Carlo return.

    :return: ``(returns, valid)``: float64 returns (``nan`` where not valid) and the boolean mask of
        transitions belonging to completed episodes.
    """
    rewards = np.asarray(rewards, dtype=np.float64).ravel()
    ends = np.asarray(dones, dtype=bool).ravel() | np.asarray(truncations, dtype=bool).ravel()
    if not rewards.shape == ends.shape:
        raise ValueError(f"rewards and dones/truncations differ in length: {rewards.size} vs {ends.size}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    returns = np.full(rewards.shape, np.nan)
    valid = np.zeros(rewards.shape, dtype=bool)
    end_positions = np.flatnonzero(ends)
    if end_positions.size == 0:
        return returns, valid
    running = 0.0
    for t in range(int(end_positions[-1]), -1, -1):
        running = rewards[t] + (0.0 if ends[t] else gamma * running)
        returns[t] = running
    valid[: end_positions[-1] + 1] = True
    return returns, valid


def encoder_jacobian_frobenius(
    encoder_fn: Callable[[th.Tensor], th.Tensor],
    obs: th.Tensor,
    n_probes: int | None = 1,
    generator: th.Generator | None = None,
) -> float:
    """Mean over the batch of ``||d encoder_fn(x_b) / d x_b||_F`` (appendix F, "Jacobian Analysis").

    ``encoder_fn`` maps a batch ``(B, ...)`` to features ``(B, ...)`` with samples independent of
    each other (no batch statistics). The appendix prints the sum of squared entries; this returns
    its square root, the Frobenius norm proper (ratios between agents square accordingly).

    :param n_probes: ``None`` -- exact, one backward pass per output dimension (small inputs
        only). ``K`` -- Hutchinson's unbiased estimate of the squared norm,
        ``||J||_F^2 = E_v ||J^T v||^2`` with ``v ~ N(0, I)`` over the outputs, from ``K``
        vector-Jacobian products (one backward pass each for the whole batch).
    :param generator: the probes' random source (the global torch RNG is never used).
    """
    if n_probes is not None and n_probes < 1:
        raise ValueError(f"n_probes must be None (exact) or >= 1, got {n_probes}")
    x = obs.detach().clone().requires_grad_(True)
    with th.enable_grad():
        out = encoder_fn(x).flatten(1)
        batch, dim = out.shape
        squared = th.zeros(batch, dtype=th.float64, device=x.device)
        if n_probes is None:
            for m in range(dim):
                (grad,) = th.autograd.grad(out[:, m].sum(), x, retain_graph=m < dim - 1)
                squared += grad.flatten(1).double().pow(2).sum(1)
        else:
            for k in range(n_probes):
                v = th.randn(out.shape, generator=generator, device=out.device, dtype=out.dtype)
                (grad,) = th.autograd.grad(out, x, grad_outputs=v, retain_graph=k < n_probes - 1)
                squared += grad.flatten(1).double().pow(2).sum(1) / n_probes
    return squared.sqrt().mean().item()


def td_loss_split(
    q: th.Tensor | np.ndarray, target: th.Tensor | np.ndarray, rewards: th.Tensor | np.ndarray
) -> tuple[float, float]:
    """Mean squared TD error ``(q - target)^2`` on zero-reward and on non-zero-reward transitions.

    ``q`` is ``(B,)`` or ``(B, heads)`` (errors are averaged over the heads); ``rewards`` are the
    rewards inside the target (n-step sums for n-step targets). On zero-reward transitions the only
    signal is the bootstrapped target (section 3.1). A group without transitions gives ``nan``.
    """
    q, target, rewards = _as_float64(q), _as_float64(target).ravel(), _as_float64(rewards).ravel()
    q = q.reshape(target.size, -1)
    errors = ((q - target[:, None]) ** 2).mean(axis=1)
    zero = rewards == 0.0
    return (
        float(errors[zero].mean()) if zero.any() else math.nan,
        float(errors[~zero].mean()) if (~zero).any() else math.nan,
    )


def q_stats(q: th.Tensor | np.ndarray) -> tuple[float, float]:
    """Mean and (population) standard deviation of the Q-values of a batch."""
    q = _as_float64(q).ravel()
    return float(q.mean()), float(q.std())


@dataclass
class SelfOverfittingDetector:
    """Flags catastrophic self-overfitting (section 3.1): the critic fits its own targets
    (Pearson(Q, target) > ``target_threshold``) but not the returns (Pearson(Q, MC) <
    ``mc_threshold``) for ``patience`` consecutive measurements. A ``nan`` resets the streak.
    """

    target_threshold: float = 0.95
    mc_threshold: float = 0.5
    patience: int = 3
    streak: int = 0

    def __post_init__(self) -> None:
        if self.patience < 1:
            raise ValueError(f"patience must be >= 1, got {self.patience}")

    def update(self, pearson_q_target: float, pearson_q_mc: float) -> bool:
        """Record one measurement; ``True`` while the condition has held ``patience`` times in a row."""
        if pearson_q_target > self.target_threshold and pearson_q_mc < self.mc_threshold:
            self.streak += 1
        else:
            self.streak = 0
        return self.streak >= self.patience


def channel_grid(maps: th.Tensor, n_channels: int = 8, columns: int = 4) -> np.ndarray:
    """The first ``n_channels`` channels of one map ``(C, H, W)`` tiled into a ``(rows*H, columns*W)``
    float image in [0, 1], each channel min-max scaled on its own (a constant channel is 0), with a
    one-pixel white border between tiles."""
    if maps.dim() != 3:
        raise ValueError(f"channel_grid expects one (C, H, W) map, got shape {tuple(maps.shape)}")
    maps = maps.detach().double().cpu()[:n_channels]
    count, height, width = maps.shape
    columns = min(columns, count)
    rows = math.ceil(count / columns)
    low = maps.amin(dim=(1, 2), keepdim=True)
    span = maps.amax(dim=(1, 2), keepdim=True) - low
    scaled = th.where(span > 0, (maps - low) / span.clamp_min(1e-300), th.zeros_like(maps)).numpy()
    grid = np.ones((rows * (height + 1) - 1, columns * (width + 1) - 1), dtype=np.float32)
    for c in range(count):
        r, col = divmod(c, columns)
        grid[r * (height + 1) : r * (height + 1) + height, col * (width + 1) : col * (width + 1) + width] = (
            scaled[c]
        )
    return grid


def _as_float64(a: th.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(a, th.Tensor):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# One critic on one fixed batch
# --------------------------------------------------------------------------------------------
class Critic(Protocol):
    """What :class:`CriticMeasurement` needs of one critic; the Q-values are computed from the
    encoder's features so that gradients can be taken w.r.t. its final feature map.

    ``module`` holds every network of the agent (its train/eval modes are saved and restored, its
    regularisers forced); ``encoder`` is the :class:`~sb3_alix.extractors.ALIXCnn` the TD loss trains
    (``None`` for an agent on states, whose features are the observations).
    """

    module: nn.Module
    encoder: ALIXCnn | None

    def outputs(self, features: th.Tensor, actions: th.Tensor) -> Any:
        """The critic's outputs at the stored actions (what :meth:`td_loss` takes)."""

    def q_values(self, outputs: Any) -> list[th.Tensor]:
        """Q of the stored actions from :meth:`outputs`, one ``(B, 1)`` tensor per head."""

    def td_target(self, batch: Any) -> Any:
        """The training target of ``batch`` (called under ``no_grad``, regularisers off)."""

    def target_values(self, target: Any) -> th.Tensor:
        """The scalar target ``(B, 1)`` of :meth:`td_target`'s target."""

    def td_loss(self, outputs: Any, target: Any) -> th.Tensor:
        """The training loss (a scalar) whose gradient at the final feature map is measured."""


class Measurement(NamedTuple):
    """One measurement: the scalars (keys of docs/diagnostics.md), the images, and the first head's
    Q-values ``(B,)`` and TD loss of the deterministic critic for callers that report more."""

    scalars: dict[str, float]
    images: dict[str, np.ndarray]
    q: np.ndarray
    td_loss: float


ENCODER_KEYS = (
    "nd_instant_released",
    "nd_instant_paper",
    "nd_accumulated_released",
    "nd_accumulated_paper",
    "nd_features_released",
    "jacobian_frobenius",
)


class CriticMeasurement:
    """The paper's measurements of one critic on one fixed batch (section 3, appendices B and F).

    Q-values, targets, Pearson correlations, TD errors and the Jacobian are those of the network's
    deterministic function (eval mode, regularisers off). The gradient of the TD loss w.r.t. the final
    feature map (ND, ``nd_features_released``, the images) is taken through the same map, or with
    ``regularize=True`` through the map with the regularisers active (LIX mixing, shifts), as training
    back-propagates through it. Measuring never changes training: modes are restored module by module,
    ``S`` never moves (:meth:`~sb3_alix.extractors.ALIXCnn.dual_steps_paused` of the critic's encoder:
    a drop-in encoder steps ``S`` inside backward passes), the global torch RNG is forked
    and seeded (``seed`` + measurement index), gradients are taken with ``torch.autograd.grad``
    w.r.t. the feature map and the input only.

    :param batch: the fixed batch, with ``observations``, ``actions`` and ``rewards`` (the rewards
        inside the target: n-step sums) and whatever the critic's ``td_target`` reads.
    :param mc_returns: the batch's discounted Monte-Carlo returns.
    :param ema_decay: per-measurement decay of the accumulated (EMA) batch-mean gradient.
    :param jacobian_batch_size: the Jacobian uses the first this-many observations (128, appendix F).
    :param jacobian_probes: Hutchinson probes (``None``: exact, tiny inputs only).
    :param n_image_channels: channels of sample 0 drawn in the feature/gradient map images.
    :param encoder_stats: measure ND, the Jacobian and the images too (else the Q statistics only).
    """

    def __init__(
        self,
        batch: Any,
        mc_returns: np.ndarray,
        ema_decay: float = 0.9,
        jacobian_batch_size: int = 128,
        jacobian_probes: int | None = 1,
        n_image_channels: int = 8,
        regularize: bool = False,
        seed: int = 0,
        encoder_stats: bool = True,
    ) -> None:
        if not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {ema_decay}")
        if jacobian_batch_size < 1:
            raise ValueError(f"jacobian_batch_size must be >= 1, got {jacobian_batch_size}")
        self.batch, self.mc_returns = batch, np.asarray(mc_returns, dtype=np.float64)
        self.ema_decay, self.jacobian_batch_size, self.jacobian_probes = (
            ema_decay,
            jacobian_batch_size,
            jacobian_probes,
        )
        self.n_image_channels, self.regularize, self.seed = n_image_channels, regularize, seed
        self.encoder_stats = encoder_stats
        self.n_measurements = 0
        self._grad_ema: th.Tensor | None = None

    def measure(self, critic: Critic) -> Measurement:
        """Measure ``critic`` now (see the class docstring for what is held fixed)."""
        with self._isolated(critic):
            result = self._compute(critic)
        self.n_measurements += 1
        return result

    @contextlib.contextmanager
    def _isolated(self, critic: Critic) -> Iterator[None]:
        module, encoder = critic.module, critic.encoder
        modes = [(m, m.training) for m in module.modules()]
        device = self.batch.observations.device
        cuda = [device.index or 0] if device.type == "cuda" else []
        try:
            with th.random.fork_rng(devices=cuda), regularization(module, False):
                th.default_generator.manual_seed(self.seed + self.n_measurements)
                if cuda:
                    th.cuda.manual_seed(self.seed + self.n_measurements)
                module.train(False)
                with contextlib.nullcontext() if encoder is None else encoder.dual_steps_paused():
                    yield
        finally:
            for m, mode in modes:
                m.training = mode

    def _compute(self, critic: Critic) -> Measurement:
        batch, encoder = self.batch, critic.encoder
        obs, actions = batch.observations, batch.actions
        encoder_stats = self.encoder_stats and encoder is not None
        with th.no_grad():
            maps = None if encoder is None else encoder.feature_maps(obs)
            target = critic.td_target(batch)
            target_values = critic.target_values(target)
        grad = None
        if maps is None:
            with th.no_grad():
                outputs = critic.outputs(obs, actions)
                loss = critic.td_loss(outputs, target)
        else:
            maps = maps.detach().requires_grad_(encoder_stats and not self.regularize)
            with th.enable_grad():
                outputs = critic.outputs(encoder.project(maps), actions)
                loss = critic.td_loss(outputs, target)
                if maps.requires_grad:
                    (grad,) = th.autograd.grad(loss, maps)
        qs = [q.detach() for q in critic.q_values(outputs)]
        scalars: dict[str, float] = {}
        images: dict[str, np.ndarray] = {}
        if encoder_stats:
            if grad is None:  # through the regularised map
                with th.no_grad(), regularization(critic.module, True):
                    maps = encoder.feature_maps(obs)
                maps.requires_grad_(True)
                with th.enable_grad():
                    reg_loss = critic.td_loss(critic.outputs(encoder.project(maps), actions), target)
                    (grad,) = th.autograd.grad(reg_loss, maps)
            scalars.update(self._gradient_stats(maps.detach(), grad))
            images = {
                "feature_maps": channel_grid(maps[0].detach(), self.n_image_channels),
                "gradient_maps": channel_grid(grad[0], self.n_image_channels),
            }
        scalars["pearson_q_target"] = pearson(qs[0], target_values)
        scalars["pearson_q_mc"] = pearson(qs[0], self.mc_returns)
        zero, nonzero = td_loss_split(th.cat(qs, dim=1), target_values, batch.rewards)
        scalars["td_loss_zero_reward"], scalars["td_loss_nonzero_reward"] = zero, nonzero
        scalars["q_mean"], scalars["q_std"] = q_stats(qs[0])
        if encoder_stats:
            probes = th.Generator(device=obs.device).manual_seed(self.seed)
            # w.r.t. the convs' input x / 255 - 0.5: the same Jacobian as w.r.t. x / 255
            scalars["jacobian_frobenius"] = encoder_jacobian_frobenius(
                encoder.convs,
                encoder.preprocess(obs[: self.jacobian_batch_size]),
                self.jacobian_probes,
                probes,
            )
        elif self.encoder_stats:  # an agent on states: no encoder to measure
            scalars.update(dict.fromkeys(ENCODER_KEYS, math.nan))
        return Measurement(scalars, images, _as_float64(qs[0]).ravel(), loss.detach().item())

    def _gradient_stats(self, maps: th.Tensor, grad: th.Tensor) -> dict[str, float]:
        mean_grad = grad.mean(0)
        self._grad_ema = (
            mean_grad
            if self._grad_ema is None
            else self.ema_decay * self._grad_ema + (1 - self.ema_decay) * mean_grad
        )
        out: dict[str, float] = {}
        for form in ("released", "paper"):
            out[f"nd_instant_{form}"] = nd_score(grad, form).item()
            out[f"nd_accumulated_{form}"] = nd_score(self._grad_ema[None], form).item()
        # the paper form divides by the squared centre: meaningless on ReLU maps full of zeros
        out["nd_features_released"] = nd_score(maps, "released").item()
        return out
