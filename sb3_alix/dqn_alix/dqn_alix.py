"""``DQNALIX``: the paper's Atari 100k agent, Data-Efficient Rainbow with an A-LIX encoder (section 5.2,
appendix table 7).

DER (van Hasselt et al. 2019) is Rainbow: double Q, dueling, noisy nets, distributional C51,
prioritised replay and n-step returns. The paper does not say which of these its A-LIX agent kept,
so each is a switch (all on by default). :class:`DER` is the same agent without A-LIX.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import LinearSchedule

from sb3_alix.buffers import (
    FrameStackNStepReplayBuffer,
    PrioritizedFrameStackNStepReplayBuffer,
    ready_to_sample,
)
from sb3_alix.checks import check_bool, check_int, check_number
from sb3_alix.common.log_keys import record_updates
from sb3_alix.common.off_policy import ALIXOffPolicyAlgorithm, bootstrapped_target, merge_options
from sb3_alix.dqn_alix.policies import CnnPolicy, DQNALIXPolicy, categorical_projection
from sb3_alix.layers import regularization

SWITCHES = ("double_q", "dueling", "noisy", "distributional", "prioritized_replay")  # Rainbow's parts


class DQNALIX(ALIXOffPolicyAlgorithm):
    """DER with an A-LIX encoder (Cetin et al. 2022, appendix D table 7), in agent steps (1 = 4 frames).

    :param learning_rate: Adam lr (1e-4).
    :param adam_eps: Adam epsilon. Default 1.5e-4, DER's value; table 7 prints 0.000015 (1.5e-5).
    :param buffer_size: replay capacity (100k).
    :param learning_starts: random actions and no updates before this many steps (1600).
    :param batch_size: 32.
    :param gamma: discount (0.99).
    :param train_freq: agent steps between update rounds (1).
    :param gradient_steps: updates per round (2: table 7's UTD ratio).
    :param target_update_interval: updates between copies of the online net into the target (1).
    :param n_steps: n-step returns (3).
    :param obs_frame_stack: frames per observation, stored once each by the replay buffer (default:
        the env's, 4 for our Atari ids).
    :param max_grad_norm: gradient clipping (10).
    :param double_q: pick the next action with the online net, evaluate it with the target.
    :param dueling: dueling head. :param noisy: noisy head (sigma0 0.1), and no epsilon-greedy.
    :param distributional: C51 (51 atoms on [-10, 10]) with cross-entropy loss; else Huber on Q.
    :param prioritized_replay: proportional prioritised replay, ``per_alpha`` 0.5, importance
        exponent annealed linearly from ``per_beta0`` (0.4) to 1 over ``learn``'s budget.
    :param exploration_fraction, exploration_initial_eps, exploration_final_eps: epsilon-greedy schedule
        (over the fraction of ``learn``'s budget), used only when ``noisy=False``.
    :param policy_kwargs: the policy's (:class:`~sb3_alix.dqn_alix.policies.DQNALIXPolicy`).
    :param regularizer: the encoder's regulariser (``None``: the class's, ``"alix"`` with the ``"atari"``
        preset; :mod:`sb3_alix.extractors`).
    :param lix_in_target: encode the TD target's ``next_obs`` with the regulariser active (``True``).
    :param precision, channels_last: the encoders' fast path (:mod:`sb3_alix.fast_path`).
    :param compile: ``torch.compile`` the networks, ND and the dual step (:mod:`sb3_alix.compiling`).
    :param replay_buffer_class: ``None``: the prioritised frame replay (the plain one without
        ``prioritized_replay``).
    :param replay_buffer_kwargs: its kwargs beside the agent's.
    :param stats_window_size, tensorboard_log, verbose, seed, device: SB3's.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy}
    policy: DQNALIXPolicy
    default_regularizer: ClassVar[str] = "alix"
    action_space_type: ClassVar[type[spaces.Space]] = spaces.Discrete
    unsaved_attributes = ("q_net", "q_net_target", "encoder", "exploration_schedule")
    saved_optimizers = ("policy.optimizer",)

    def __init__(
        self,
        policy: str | type[DQNALIXPolicy] = "CnnPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 1e-4,
        adam_eps: float = 1.5e-4,
        buffer_size: int = 100_000,
        learning_starts: int = 1600,
        batch_size: int = 32,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 2,
        target_update_interval: int = 1,
        n_steps: int = 3,
        obs_frame_stack: int | None = None,
        max_grad_norm: float = 10.0,
        double_q: bool = True,
        dueling: bool = True,
        noisy: bool = True,
        distributional: bool = True,
        prioritized_replay: bool = True,
        per_alpha: float = 0.5,
        per_beta0: float = 0.4,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.01,
        policy_kwargs: dict[str, Any] | None = None,
        regularizer: str | None = None,
        lix_in_target: bool = True,
        precision: str = "float32",
        channels_last: bool = False,
        compile: bool = False,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        check_number("adam_eps", adam_eps, above=0)
        check_int("target_update_interval", target_update_interval, 1)
        check_number("max_grad_norm", max_grad_norm, above=0)
        for name, flag in zip(
            SWITCHES, (double_q, dueling, noisy, distributional, prioritized_replay), strict=True
        ):
            check_bool(name, flag)
        check_number("per_alpha", per_alpha, 0, 1)
        check_number("per_beta0", per_beta0, 0, 1)
        check_number("exploration_fraction", exploration_fraction, 0, 1)
        check_number("exploration_initial_eps", exploration_initial_eps, 0, 1)
        check_number("exploration_final_eps", exploration_final_eps, 0, 1)
        self.prioritized_replay = prioritized_replay  # picks the default replay buffer (checked by the base)
        heads = {"dueling": dueling, "noisy": noisy, "distributional": distributional}
        policy_kwargs = merge_options(policy_kwargs, heads, "policy_kwargs")
        policy_kwargs["optimizer_kwargs"] = {"eps": adam_eps, **(policy_kwargs.get("optimizer_kwargs") or {})}
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=1.0,  # the target is copied (target_update_interval), no EMA
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            n_steps=n_steps,
            obs_frame_stack=obs_frame_stack,
            policy_kwargs=policy_kwargs,
            regularizer=regularizer,
            lix_in_target=lix_in_target,
            precision=precision,
            channels_last=channels_last,
            compile=compile,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
        )
        self.adam_eps = adam_eps
        self.target_update_interval = target_update_interval
        self.max_grad_norm = max_grad_norm
        self.double_q, self.dueling, self.noisy, self.distributional = (
            double_q,
            dueling,
            noisy,
            distributional,
        )
        self.per_alpha, self.per_beta0 = per_alpha, per_beta0
        self.exploration_fraction = exploration_fraction
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_rate = 0.0
        if _init_setup_model:
            self._setup_model()

    def default_buffer_class(self) -> type[FrameStackNStepReplayBuffer]:
        if self.prioritized_replay:
            return PrioritizedFrameStackNStepReplayBuffer
        return FrameStackNStepReplayBuffer

    def _replay_options(self) -> dict[str, Any]:
        # Atari episodes last hundreds of agent steps: a start-frame ring for >= 100-step episodes
        # keeps replay at ~1.015 frames per transition (the default 25 gives ~1.045)
        per = {"alpha": self.per_alpha, "beta": self.per_beta0} if self.prioritized_replay else {}
        return {"min_episode_length": 100, **per}

    def _setup_model(self) -> None:
        super()._setup_model()
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target
        self.encoder = self.q_net.encoder

    def _on_step(self) -> None:
        progress = 1.0 - self._current_progress_remaining
        if isinstance(self.replay_buffer, PrioritizedFrameStackNStepReplayBuffer):
            self.replay_buffer.beta = self.per_beta0 + (1.0 - self.per_beta0) * progress
            self.logger.record("rollout/per_beta", self.replay_buffer.beta)
        if not self.noisy:
            self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
            self.logger.record("rollout/exploration_rate", self.exploration_rate)

    # ------------------------------------------------------------------------------------------
    # The critic maths (the diagnostics' critic protocol), used by train() and by the diagnostics
    # ------------------------------------------------------------------------------------------
    def outputs(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The online head's output at the stored ``actions``, from encoder ``features``: C51 atom
        logits ``(B, N)``, else Q ``(B, 1)``."""
        outputs = self.q_net.head(features)
        rows = th.arange(outputs.shape[0], device=outputs.device)
        current = outputs[rows, actions.long().view(-1)]
        return current if self.distributional else current.unsqueeze(1)

    def q_values(self, outputs: th.Tensor) -> list[th.Tensor]:
        """Q of the stored actions from :meth:`outputs` (C51: the atom distribution's mean), as one
        ``(B, 1)`` tensor (one head)."""
        q = self.policy.expected_q(outputs)
        return [q.unsqueeze(1) if self.distributional else q]

    @th.no_grad()
    def td_target(self, data: Any) -> th.Tensor:
        """The n-step target of ``data`` (a replay sample): C51's projected distribution ``(B, N)``
        (Bellemare et al. 2017, eq. 7), else ``R + (1 - d) gamma^m Q'(s', a')`` ``(B, 1)``; ``a'`` the
        online net's argmax with ``double_q``, else the target net's. The encoders regularise as
        their mode (or a :func:`~sb3_alix.layers.regularization` block around the call) says."""
        policy = self.policy
        discounts = data.discounts if data.discounts is not None else self.gamma
        next_target = self.q_net_target(data.next_observations)
        selector = self.q_net(data.next_observations) if self.double_q else next_target
        next_actions = policy.expected_q(selector).argmax(dim=1)
        next_outputs = next_target[th.arange(next_actions.shape[0], device=next_actions.device), next_actions]
        if self.distributional:
            return categorical_projection(
                next_outputs.softmax(-1), data.rewards, discounts, data.dones, policy.support
            )
        return bootstrapped_target(data.rewards, data.dones, discounts, next_outputs.unsqueeze(1))

    def target_values(self, target: th.Tensor) -> th.Tensor:
        """The scalar target ``(B, 1)`` of :meth:`td_target` (C51: the projected distribution's mean)."""
        if not self.distributional:
            return target
        return (target * self.policy.support).sum(-1, keepdim=True)

    def td_losses(self, outputs: th.Tensor, target: th.Tensor) -> th.Tensor:
        """Per-sample TD losses ``(B,)``: C51's cross-entropy to the projected target, else Huber on Q."""
        if self.distributional:
            return -(target * outputs.log_softmax(-1)).sum(-1)
        return F.smooth_l1_loss(outputs, target, reduction="none").view(-1)

    def td_loss(self, outputs: th.Tensor, target: th.Tensor) -> th.Tensor:
        """The unweighted mean of :meth:`td_losses` (training weights them by the priorities)."""
        return self.td_losses(outputs, target).mean()

    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        if not ready_to_sample(self.replay_buffer):
            return  # no n-step window stored yet, e.g. a loaded model refilling a fresh buffer
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            self._begin_update()
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            self.policy.reset_noise()
            with regularization(self.policy, None if self.lix_in_target else False):
                target = self.td_target(data)
            per_sample = self.td_losses(self.outputs(self.encoder(data.observations), data.actions), target)
            weights = getattr(data, "weights", None)
            loss = (per_sample * weights.view(-1)).mean() if weights is not None else per_sample.mean()
            self.policy.optimizer.zero_grad()
            self.encoder.nd_probe.measure_next(self._measures_nd())
            loss.backward()
            self.encoder.dual_step()  # eq. 3: one Adam step of S on the ND this backward measured
            th.nn.utils.clip_grad_norm_(self.q_net.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            if weights is not None:
                self.replay_buffer.update_priorities(
                    data.indices, data.env_indices, per_sample.detach().cpu().numpy()
                )
            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                self.q_net_target.load_state_dict(self.q_net.state_dict())
            losses.append(loss.detach())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        record_updates(self.logger, self.encoder, loss=losses)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Greedy (``deterministic``), noisy-net or epsilon-greedy (``noisy=False``) actions."""
        if not deterministic and not self.noisy and np.random.rand() < self.exploration_rate:
            if self.policy.is_vectorized_observation(observation):
                n_batch = observation.shape[0]  # type: ignore[union-attr]
                action = np.array([self.action_space.sample() for _ in range(n_batch)])
            else:
                action = np.array(self.action_space.sample())
            return action, state
        return self.policy.predict(observation, state, episode_start, deterministic)


class DER(DQNALIX):
    """Data-Efficient Rainbow (van Hasselt et al. 2019) in the same agent: no encoder regulariser."""

    default_regularizer = "none"
