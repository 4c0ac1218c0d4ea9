"""Pure measurement functions of the paper's analysis (section 3, appendices B and F).

Nothing here reads a model, a buffer or a logger; :mod:`sb3_alix.callbacks` wires them to SB3.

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

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th

__all__ = [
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
