"""What the offline experiment records on a fixed batch (paper Figures 2, 3 and 7, appendix B.3).

* Q-values (mean, std, quantiles), Pearson(Q, SARSA target) and Pearson(Q, Monte-Carlo return)
  (Figure 3), the TD error on zero / non-zero reward transitions (Figure 2): the encoder in eval
  mode (regularisers off), as :class:`sb3_alix.callbacks.ALIXDiagnosticsCallback` measures them.
* ND of the critic loss's gradient w.r.t. the final feature map (Figure 7), instantaneous and
  accumulated (a per-position EMA of the batch-mean gradient), both forms of
  :func:`~sb3_alix.layers.nd_score`: here the regularisers are *on*, since the smoothing of
  random shifts and LIX acts on the gradients that training sees.
* the encoder's input-Jacobian Frobenius norm on 128 observations (appendix B.3).

A second probe with ``encoder_stats=False`` measures the Q statistics on *held-out* episodes of the
same random policy: SARSA with the data's next action has the transitions' own Monte-Carlo returns as
its tabular fixed point, so on the training batch a critic that memorises its data also fits the
returns; only unseen episodes tell fitting the returns from memorising them (docs/analysis.md).

All of it runs under a forked, seeded torch RNG with A-LIX's dual updates paused, so measuring
never changes the training run. Q is the first head's.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th

from sb3_alix.analysis.agents import AgentData, OfflineAgent
from sb3_alix.diagnostics import (
    encoder_jacobian_frobenius,
    pearson,
    q_stats,
    td_loss_split,
)
from sb3_alix.layers import dual_updates_paused, nd_score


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
        self.batch = data.batch(idx)
        self.mc_returns = data.mc_returns[idx]
        self.seed, self.ema_decay, self.jacobian_size = seed, ema_decay, jacobian_size
        self.encoder_stats = encoder_stats
        self.count = 0
        self._grad_ema: th.Tensor | None = None

    def measure(self, agent: OfflineAgent) -> dict[str, float]:
        device = self.batch.obs.device
        cuda = [device.index or 0] if device.type == "cuda" else []
        training = agent.training
        try:
            with th.random.fork_rng(devices=cuda), dual_updates_paused():
                th.manual_seed(self.seed + self.count)
                agent.train(False)
                with th.no_grad():
                    target = agent.td_target(self.batch)
                out = self._q_statistics(agent, target)
                if self.encoder_stats:
                    out.update(self._encoder_statistics(agent, target))
        finally:
            agent.train(training)
        self.count += 1
        return out

    def _q_statistics(self, agent: OfflineAgent, target: th.Tensor) -> dict[str, float]:
        batch = self.batch
        with th.no_grad():
            features = agent.encode(batch.obs)
            q1, q2 = agent.critic(features, batch.actions)
            loss = agent.critic_loss(features, batch.actions, target).item()
        q = q1.squeeze(1).cpu().numpy().astype(np.float64)
        out = {"pearson_q_target": pearson(q1, target), "pearson_q_mc": pearson(q1, self.mc_returns)}
        out["q_mean"], out["q_std"] = q_stats(q)
        out["q_p10"], out["q_median"], out["q_p90"] = (float(v) for v in np.quantile(q, [0.1, 0.5, 0.9]))
        out["td_error_zero_reward"], out["td_error_nonzero_reward"] = td_loss_split(
            th.cat([q1, q2], dim=1), target, batch.rewards
        )
        out["td_loss_fixed"] = loss
        return out

    def _encoder_statistics(self, agent: OfflineAgent, target: th.Tensor) -> dict[str, float]:
        keys = ("nd_instant_released", "nd_instant_paper", "nd_accumulated_released", "nd_accumulated_paper")
        out = dict.fromkeys((*keys, "nd_train", "jacobian_frobenius", "alix_S"), math.nan)
        encoder = agent.encoder
        if encoder is None:
            return out
        batch = self.batch
        obs = batch.obs.float() / 255.0
        with th.no_grad():
            encoder.train(True)  # the regularised map, as training back-propagates through it
            maps = encoder.feature_maps(obs)
            encoder.train(False)
        maps.requires_grad_(True)
        with th.enable_grad():
            (grad,) = th.autograd.grad(agent.critic_loss(maps.flatten(1), batch.actions, target), maps)
        mean_grad = grad.mean(0, keepdim=True)
        self._grad_ema = (
            mean_grad
            if self._grad_ema is None
            else self.ema_decay * self._grad_ema + (1 - self.ema_decay) * mean_grad
        )
        for form in ("released", "paper"):
            out[f"nd_instant_{form}"] = nd_score(grad, form).item()
            out[f"nd_accumulated_{form}"] = nd_score(self._grad_ema, form).item()
        nd_train = encoder.nd_probe.pop_mean_nd()  # mean over the training steps since the last call
        out["nd_train"] = math.nan if nd_train is None else nd_train
        probes = th.Generator(device=obs.device).manual_seed(self.seed)
        out["jacobian_frobenius"] = encoder_jacobian_frobenius(
            encoder.feature_maps, obs[: self.jacobian_size], n_probes=1, generator=probes
        )
        if encoder.adaptive_shift is not None:
            out["alix_S"] = encoder.adaptive_shift.S.item()
        return out
