"""Pieces shared by our off-policy agents (TD3ALIX, DQNALIX): the encoder's regulariser choice,
the default frame-deduplicating n-step replay buffer, the A-LIX logging, and the n-step bootstrapped
TD target that every critic in this package (and every diagnostics adapter) builds its target with.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_alix.buffers import FrameStackNStepReplayBuffer, ready_to_sample
from sb3_alix.extractors import ALIXCnn
from sb3_alix.fast_path import check_fast_path


def bootstrapped_target(
    rewards: th.Tensor, dones: th.Tensor, discounts: th.Tensor | float, next_value: th.Tensor
) -> th.Tensor:
    """The n-step TD target ``R + (1 - d) * gamma^m * V(s')`` (paper section 2, eq. 1 with n-step returns).

    :param rewards: ``(B, 1)`` n-step discounted reward sums; :param dones: ``(B, 1)`` 1 where the window
        ends in a termination; :param discounts: ``(B, 1)`` ``gamma^m`` of each window (or one float);
    :param next_value: ``(B, 1)`` values of the next state, or ``(B, N)`` / ``(1, N)`` atoms (C51).
    """
    return rewards + (1 - dones) * discounts * next_value


def with_encoder_options(
    policy_kwargs: dict[str, Any] | None,
    default_regularizer: str,
    regularizer: str | None = None,
    precision: str = "float32",
    channels_last: bool = False,
) -> dict[str, Any]:
    """``policy_kwargs`` whose ``encoder_kwargs`` carry an algorithm's encoder arguments: ``regularizer``
    (else ``encoder_kwargs``' own, else ``default_regularizer``) and the fast path (``precision``,
    ``channels_last``: :mod:`sb3_alix.fast_path`; set only when not the default, so a float32 run's
    kwargs are what they always were). A different value already in ``encoder_kwargs`` is an error,
    not silently overridden.
    """
    check_fast_path(precision, channels_last)
    policy_kwargs = dict(policy_kwargs or {})
    encoder_kwargs = dict(policy_kwargs.get("encoder_kwargs", {}))
    given = {"regularizer": regularizer, "precision": precision, "channels_last": channels_last}
    given = {k: v for k, v in given.items() if v not in (None, "float32", False)}
    for key, value in given.items():
        if encoder_kwargs.get(key, value) != value:
            raise ValueError(
                f"{key}={value!r} conflicts with policy_kwargs.encoder_kwargs.{key}={encoder_kwargs[key]!r}"
            )
    encoder_kwargs.update(given)
    encoder_kwargs.setdefault("regularizer", default_regularizer)
    policy_kwargs["encoder_kwargs"] = encoder_kwargs
    return policy_kwargs


def use_frame_replay(
    algo: OffPolicyAlgorithm,
    obs_frame_stack: int,
    buffer_class: type[FrameStackNStepReplayBuffer] = FrameStackNStepReplayBuffer,
    **buffer_defaults: Any,
) -> None:
    """Unless the user chose a buffer: ours, with the algorithm's ``n_steps`` and ``gamma``
    (SB3 sets up n-step returns only for its own buffers). User ``replay_buffer_kwargs`` win.
    """
    if algo.replay_buffer_class is None:
        algo.replay_buffer_class = buffer_class
        algo.replay_buffer_kwargs = {
            "n_steps": algo.n_steps,
            "gamma": algo.gamma,
            "frame_stack": obs_frame_stack,
            **buffer_defaults,
            **algo.replay_buffer_kwargs,
        }


@contextlib.contextmanager
def frame_replay_warning_silenced(algo: OffPolicyAlgorithm) -> Iterator[None]:
    """SB3's ``_setup_model`` warns that it sets up no n-step returns for a custom buffer; ours
    computes them itself, so inside this block that warning is dropped for our buffers only.
    """
    with warnings.catch_warnings():
        if issubclass(algo.replay_buffer_class, FrameStackNStepReplayBuffer):
            warnings.filterwarnings("ignore", message=".*n_steps.*is ignored")
        yield


def record_updates(
    logger: Logger, encoder: ALIXCnn, prefix: str = "alix", **per_update: list[th.Tensor]
) -> None:
    """Log ``train/<name>``, the mean of each list of per-update scalar tensors, with ``<prefix>/nd``
    (the mean ND since the last call) and ``<prefix>/S`` (the radius now, pixels; ``prefix`` is
    ``alix`` for the critic's encoder), all read from the device in one transfer: one host
    synchronisation per ``train()`` call, none per update.
    """
    nd = encoder.nd_probe.pop_mean_nd()
    shift = encoder.adaptive_shift
    scalars = [t.detach().reshape(()) for values in per_update.values() for t in values]
    scalars += [t.reshape(()) for t in (nd, None if shift is None else shift.S) if t is not None]
    host = th.stack(scalars).tolist() if scalars else []
    start = 0
    for name, values in per_update.items():
        logger.record(f"train/{name}", np.mean(host[start : start + len(values)]))
        start += len(values)
    if nd is not None:
        logger.record_mean(f"{prefix}/nd", host[start])
        start += 1
    if shift is not None:
        logger.record(f"{prefix}/S", host[start])


def announce_replay_refill(algo: OffPolicyAlgorithm, reset_num_timesteps: bool) -> None:
    """Say once, at ``learn()``, that updates wait for the replay to refill: a loaded model continued
    (past ``learning_starts``) without its buffer trains only once the buffer can serve a batch."""
    continuing = not reset_num_timesteps and algo.num_timesteps > algo.learning_starts
    if algo.verbose >= 1 and continuing and not ready_to_sample(algo.replay_buffer):
        print(
            f"{type(algo).__name__}: the replay buffer holds no sampleable transition (a loaded "
            "model continuing without its buffer?): updates wait until it can serve a batch"
        )
