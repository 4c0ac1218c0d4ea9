"""The A-LIX scalars' log keys, one table for training (TensorBoard) and the offline experiment.

``S`` is the shift radius in pixels, ``nd`` the mean ND of the final feature map's gradient since the
last record (paper section 3.3, eq. 2). The critic's encoder logs under ``alix/``; another encoder
under ``alix/<module path>/`` (e.g. ``alix/actor/S`` for SAC's actor extractor). :func:`record_updates`
writes them to the SB3 logger (our agents' ``train()``, ``ALIXLoggingCallback``); the offline
experiment's curves carry the same keys.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch as th

if TYPE_CHECKING:
    from stable_baselines3.common.logger import Logger

    from sb3_alix.extractors import ALIXCnn

ALIX_PREFIX = "alix"
SHIFT = "S"
ND = "nd"


def alix_key(scalar: str, prefix: str = ALIX_PREFIX) -> str:
    """``<prefix>/<scalar>``, e.g. ``alix/S``; ``scalar`` is :data:`SHIFT` or :data:`ND`."""
    if scalar not in (SHIFT, ND):
        raise ValueError(f"scalar = {scalar!r}: must be {SHIFT!r} or {ND!r}")
    return f"{prefix}/{scalar}"


def record_updates(
    logger: Logger, encoder: ALIXCnn, prefix: str = ALIX_PREFIX, **per_update: list[th.Tensor]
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
        logger.record_mean(alix_key(ND, prefix), host[start])
        start += 1
    if shift is not None:
        logger.record(alix_key(SHIFT, prefix), host[start])
