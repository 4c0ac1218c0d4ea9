"""Q-networks of the Atari 100k agent: A-LIX encoder, then Rainbow heads as switches (paper table 7).

* :class:`NoisyLinear` -- factorised Gaussian noisy layer (Fortunato et al. 2018, eqs. 10-11).
* :func:`categorical_projection` -- C51's projection of the n-step target distribution onto the
  fixed support (Bellemare et al. 2017, eq. 7).
* :class:`DuelingHead` / :class:`QHead` -- ``features -> hidden 256 -> Q`` (or atom logits), with the
  dueling combination ``V + A - mean_a A`` (Wang et al. 2016, eq. 9).
* :class:`DQNALIXPolicy` -- online and target Q-networks, each ``ALIXCnn(arch="atari")`` + head; the
  target's encoder mixes with the online encoder's ``S`` (one ``S`` whatever the target interval).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_alix.checks import check_bool, check_int, check_number, is_number, require
from sb3_alix.common.off_policy import bootstrapped_target
from sb3_alix.common.policies import ALIXPolicy
from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import AdaptiveShift


class NoisyLinear(nn.Module):
    """``y = (mu_w + sigma_w * eps_w) x + mu_b + sigma_b * eps_b`` with factorised noise.

    ``eps_w = f(eps_out) f(eps_in)^T``, ``f(x) = sign(x) sqrt|x|``; init ``mu ~ U(-1/sqrt(p), 1/sqrt(p))``,
    ``sigma = sigma0 / sqrt(p)`` for ``p`` inputs. Noisy in training mode (the noise drawn by the last
    :meth:`reset_noise`), the mean weights ``mu`` in eval mode.
    """

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.1) -> None:
        super().__init__()
        self.in_features, self.out_features, self.sigma0 = in_features, out_features, sigma0
        bound = 1 / math.sqrt(in_features)
        self.weight_mu = nn.Parameter(th.empty(out_features, in_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(th.full((out_features, in_features), sigma0 * bound))
        self.bias_mu = nn.Parameter(th.empty(out_features).uniform_(-bound, bound))
        self.bias_sigma = nn.Parameter(th.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_in", th.zeros(in_features), persistent=False)
        self.register_buffer("eps_out", th.zeros(out_features), persistent=False)
        self.reset_noise()

    @th.no_grad()
    def reset_noise(self) -> None:
        """Draw fresh factorised noise (used by the next training-mode forward passes)."""
        for eps in (self.eps_in, self.eps_out):
            eps.normal_()
            eps.copy_(eps.sign() * eps.abs().sqrt())

    def forward(self, x: th.Tensor) -> th.Tensor:
        if not self.training:
            return nn.functional.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * th.outer(self.eps_out, self.eps_in)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        return nn.functional.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, sigma0={self.sigma0}"


def _mlp(in_dim: int, hidden_dim: int, out_dim: int, noisy: bool, sigma0: float) -> nn.Sequential:
    def linear(i: int, o: int) -> nn.Module:
        return NoisyLinear(i, o, sigma0) if noisy else nn.Linear(i, o)

    return nn.Sequential(linear(in_dim, hidden_dim), nn.ReLU(), linear(hidden_dim, out_dim))


class QHead(nn.Module):
    """``features -> hidden -> n_actions * n_atoms``; output ``(B, A)`` or ``(B, A, n_atoms)``."""

    def __init__(
        self, in_dim: int, n_actions: int, hidden_dim: int, n_atoms: int, noisy: bool, sigma0: float
    ) -> None:
        super().__init__()
        self.n_actions, self.n_atoms = n_actions, n_atoms
        self.net = _mlp(in_dim, hidden_dim, n_actions * n_atoms, noisy, sigma0)

    def forward(self, features: th.Tensor) -> th.Tensor:
        out = self.net(features).view(-1, self.n_actions, self.n_atoms)
        return out.squeeze(-1) if self.n_atoms == 1 else out


def dueling_combine(value: th.Tensor, advantages: th.Tensor) -> th.Tensor:
    """Wang et al. 2016 eq. 9: ``Q = V + A - mean_a A``; ``value`` ``(B, 1, ...)``, ``advantages`` ``(B, A, ...)``."""
    return value + advantages - advantages.mean(dim=1, keepdim=True)


class DuelingHead(QHead):
    """Value and advantage streams (each ``features -> hidden -> ...``) combined by :func:`dueling_combine`
    (per atom for the distributional head, as in Rainbow)."""

    def __init__(
        self, in_dim: int, n_actions: int, hidden_dim: int, n_atoms: int, noisy: bool, sigma0: float
    ) -> None:
        super().__init__(in_dim, n_actions, hidden_dim, n_atoms, noisy, sigma0)
        self.value = _mlp(in_dim, hidden_dim, n_atoms, noisy, sigma0)

    def forward(self, features: th.Tensor) -> th.Tensor:
        advantages = self.net(features).view(-1, self.n_actions, self.n_atoms)
        value = self.value(features).view(-1, 1, self.n_atoms)
        out = dueling_combine(value, advantages)
        return out.squeeze(-1) if self.n_atoms == 1 else out


class QNetwork(nn.Module):
    """Encoder and head; ``forward`` takes observations as stored (``uint8``; the encoder scales them,
    :meth:`~sb3_alix.extractors.ALIXCnn.preprocess`)."""

    def __init__(self, encoder: ALIXCnn, head: QHead) -> None:
        super().__init__()
        self.encoder, self.head = encoder, head

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.head(self.encoder(observations))

    def reset_noise(self) -> None:
        for module in self.head.modules():
            if isinstance(module, NoisyLinear):
                module.reset_noise()


def categorical_projection(
    next_probs: th.Tensor, rewards: th.Tensor, discounts: th.Tensor, dones: th.Tensor, support: th.Tensor
) -> th.Tensor:
    """C51's projected target distribution (Bellemare et al. 2017, eq. 7).

    Each atom ``z_j`` of the next-state distribution moves to ``Tz_j = clip(r + (1 - d) gamma^n z_j,
    v_min, v_max)`` and splits its probability between the two nearest support atoms in proportion to
    proximity: ``m_i = sum_j p_j max(0, 1 - |Tz_j - z_i| / dz)``.

    :param next_probs: ``(B, N)``; :param rewards: ``(B, 1)`` n-step returns; :param discounts: ``(B, 1)``
        ``gamma^m`` (or a float); :param dones: ``(B, 1)``; :param support: ``(N,)`` evenly spaced atoms.
    :return: ``(B, N)`` target probabilities.
    """
    v_min, v_max = support[0], support[-1]
    delta = (v_max - v_min) / (support.numel() - 1)
    target_atoms = bootstrapped_target(rewards, dones, discounts, support.unsqueeze(0)).clamp(v_min, v_max)
    weights = (1 - (target_atoms.unsqueeze(1) - support.view(1, -1, 1)).abs() / delta).clamp(min=0)
    return (weights * next_probs.unsqueeze(1)).sum(-1)


class DQNALIXPolicy(ALIXPolicy):
    """Online ``q_net`` and target ``q_net_target``: ``ALIXCnn(arch="atari")`` then a Q head.

    The target network's encoder holds the online encoder's :class:`~sb3_alix.layers.AdaptiveShift`
    (the same module, so the same ``S`` and Adam state): its A-LIX layers mix with the current ``S``
    between target copies too, and ``alix/S`` is the only radius there is.

    :param features_dim: encoder projection width (50, table 7).
    :param hidden_dim: head hidden width (256, table 7).
    :param dueling: value/advantage streams.
    :param noisy: noisy linear layers in the head (sigma0 below); acting with ``deterministic=False``
        draws fresh noise per call, ``deterministic=True`` uses the mean weights.
    :param sigma0: noisy-net initial noise scale (0.1, table 7).
    :param distributional: C51 head with ``n_atoms`` atoms on ``[v_min, v_max]``.
    :param encoder_kwargs: passed to :class:`~sb3_alix.extractors.ALIXCnn` (``regularizer``, ``preset``, ...).
    """

    default_arch = "atari"
    trained_networks = ("q_net", "q_net_target")
    compiled_heads = ("q_net.head", "q_net_target.head")
    constructor_attributes = (
        *ALIXPolicy.constructor_attributes,
        "dueling",
        "noisy",
        "sigma0",
        "distributional",
        "n_atoms",
        "v_min",
        "v_max",
    )

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        action_space: gym.spaces.Discrete,
        lr_schedule: Schedule,
        features_dim: int = 50,
        hidden_dim: int = 256,
        dueling: bool = True,
        noisy: bool = True,
        sigma0: float = 0.1,
        distributional: bool = True,
        n_atoms: int = 51,
        v_min: float = -10.0,
        v_max: float = 10.0,
        encoder_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        self.check_options(
            features_dim, hidden_dim, dueling, noisy, sigma0, distributional, n_atoms, v_min, v_max,
            encoder_kwargs, normalize_images,
        )  # fmt: skip
        encoder_kwargs = dict(encoder_kwargs or {})
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=ALIXCnn,
            features_extractor_kwargs=self.encoder_options(encoder_kwargs, features_dim),
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.features_dim, self.hidden_dim, self.encoder_kwargs = features_dim, hidden_dim, encoder_kwargs
        self.dueling, self.noisy, self.sigma0 = dueling, noisy, sigma0
        self.distributional, self.n_atoms, self.v_min, self.v_max = distributional, n_atoms, v_min, v_max
        self.register_buffer(
            "support", th.linspace(v_min, v_max, n_atoms) if distributional else th.zeros(1), persistent=False
        )
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net(adaptive_shift=self.q_net.encoder.adaptive_shift)
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.requires_grad_(False)
        self.optimizer = self.optimizer_class(
            self.q_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    @classmethod
    def fixed_encoder_options(cls, features_dim: int) -> dict[str, Any]:
        return {"features_dim": features_dim, "dual_step_in_backward": False}

    @classmethod
    def check_options(
        cls,
        features_dim: int,
        hidden_dim: int,
        dueling: bool,
        noisy: bool,
        sigma0: float,
        distributional: bool,
        n_atoms: int,
        v_min: float,
        v_max: float,
        encoder_kwargs: dict[str, Any] | None,
        normalize_images: bool,
    ) -> None:
        """The constructor's checks (before anything is built)."""
        cls.check_shared_options(features_dim, hidden_dim, encoder_kwargs, normalize_images)
        check_bool("dueling", dueling)
        check_bool("noisy", noisy)
        check_bool("distributional", distributional)
        check_number("sigma0", sigma0, 0)
        check_int("n_atoms", n_atoms, 2)
        check_number("v_min", v_min)
        require(is_number(v_max) and v_max > v_min, "v_max", v_max, f"a number > v_min ({v_min})")

    def make_q_net(self, adaptive_shift: AdaptiveShift | None = None) -> QNetwork:
        """A Q-network; its encoder shares ``adaptive_shift`` (the online ``S``) when one is given."""
        kwargs = self.features_extractor_kwargs
        encoder = self.features_extractor_class(
            self.observation_space,
            **(kwargs if adaptive_shift is None else {**kwargs, "adaptive_shift": adaptive_shift}),
        )
        head_class = DuelingHead if self.dueling else QHead
        n_atoms = self.n_atoms if self.distributional else 1
        head = head_class(
            encoder.features_dim, int(self.action_space.n), self.hidden_dim, n_atoms, self.noisy, self.sigma0
        )
        return QNetwork(encoder, head).to(self.device)

    def expected_q(self, output: th.Tensor) -> th.Tensor:
        """Expected Q from a network output: ``(B, A)`` from ``(B, A[, N])``, or ``(B,)`` from the
        outputs at one action each ``(B[, N])``; C51's atom logits are averaged over the support."""
        if not self.distributional:
            return output
        return (output.softmax(-1) * self.support).sum(-1)

    def reset_noise(self) -> None:
        """Fresh noise for both networks (a no-op without noisy layers)."""
        self.q_net.reset_noise()
        self.q_net_target.reset_noise()

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        if self.noisy and not deterministic:
            # noisy-net exploration: fresh noise per action selection, the encoder keeps its mode
            head_mode = self.q_net.head.training
            self.q_net.reset_noise()
            self.q_net.head.train(True)
            try:
                output = self.q_net(observation)
            finally:
                self.q_net.head.train(head_mode)
        else:
            output = self.q_net(observation)
        return self.expected_q(output).argmax(dim=1)


CnnPolicy = DQNALIXPolicy
