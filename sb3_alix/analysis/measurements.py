"""What the offline experiment records on a fixed batch (paper Figures 2, 3 and 7, appendix B.3).

The measurement is :class:`sb3_alix.diagnostics.CriticMeasurement`, the same as the online
:class:`~sb3_alix.callbacks.ALIXDiagnosticsCallback`'s, with the same keys (docs/diagnostics.md):
Q statistics, Pearson(Q, SARSA target) and Pearson(Q, Monte-Carlo return) (Figure 3), the TD error
on zero / non-zero reward transitions (Figure 2) of the deterministic critic (eval mode, regularisers
off); ND of the critic loss's gradient w.r.t. the final feature map (Figure 7), instantaneous and
accumulated, taken with the regularisers *on* (``regularize=True``: the smoothing of random shifts
and LIX acts on the gradients that training sees); the encoder's input-Jacobian norm on 128
observations (appendix B.3). On top: Q quantiles, the fixed batch's TD loss (``td_loss_fixed``), and
under training's keys (:mod:`sb3_alix.common.log_keys`) the mean ND of the training steps since the
last measurement (``alix/nd``) and the radius ``alix/S``.

A second probe with ``encoder_stats=False`` measures the Q statistics on *held-out* episodes of the
same random policy: SARSA with the data's next action has the transitions' own Monte-Carlo returns as
its tabular fixed point, so on the training batch a critic that memorises its data also fits the
returns; only unseen episodes tell fitting the returns from memorising them (docs/analysis.md).
"""

from __future__ import annotations

import math

import numpy as np

from sb3_alix.analysis.agents import AgentData, OfflineAgent
from sb3_alix.common.log_keys import ND, SHIFT, alix_key
from sb3_alix.diagnostics import CriticMeasurement


def fixed_batch_indices(mc_valid: np.ndarray, size: int, seed: int) -> np.ndarray:
    """``size`` transitions of completed episodes, uniformly without replacement, sorted."""
    candidates = np.flatnonzero(mc_valid)
    if candidates.size < size:
        raise ValueError(
            f"the fixed batch needs {size} transitions of completed episodes, the data has {candidates.size}"
        )
    return np.sort(np.random.default_rng(seed).choice(candidates, size, replace=False))


class CriticProbe:
    """Measures one agent on the fixed batch ``idx`` of its :class:`AgentData`.

    :param ema_decay: per-measurement decay of the accumulated gradient (as the callback's, 0.9).
    :param jacobian_size: observations of the batch used for the Jacobian norm (128, appendix B.3).
    :param encoder_stats: also measure ND and the Jacobian (else only the Q statistics).
    """

    def __init__(
        self,
        data: AgentData,
        idx: np.ndarray,
        seed: int = 0,
        ema_decay: float = 0.9,
        jacobian_size: int = 128,
        encoder_stats: bool = True,
    ) -> None:
        self.measurement = CriticMeasurement(
            data.batch(idx),
            data.mc_returns[idx],
            ema_decay=ema_decay,
            jacobian_batch_size=jacobian_size,
            regularize=True,
            seed=seed,
            encoder_stats=encoder_stats,
        )

    def measure(self, agent: OfflineAgent) -> dict[str, float]:
        result = self.measurement.measure(agent)
        out = dict(result.scalars)
        out["q_p10"], out["q_median"], out["q_p90"] = (
            float(v) for v in np.quantile(result.q, [0.1, 0.5, 0.9])
        )
        out["td_loss_fixed"] = result.td_loss
        if self.measurement.encoder_stats:
            encoder = agent.encoder
            nd = None if encoder is None else encoder.nd_probe.pop_mean_nd()  # since the last call
            out[alix_key(ND)] = math.nan if nd is None else nd.item()
            shift = None if encoder is None else encoder.adaptive_shift
            out[alix_key(SHIFT)] = math.nan if shift is None else shift.S.item()
        return out
