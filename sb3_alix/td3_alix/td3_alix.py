"""``TD3ALIX``: the paper's DMC agent (A-LIX in DrQ-v2's DDPG, paper section 5.1, appendix table 6).

The encoder's regulariser is a choice within the same agent; each has its own class (and so its
own rl-zoo3 key): :class:`TD3ALIX` (A-LIX, default), :class:`TD3LIX` (LIX with a fixed S),
:class:`DrQV2` (random shifts), :class:`DrQV2Adaptive` (random shifts with an A-LIX-tuned radius)
and :class:`TD3NoAug` (none).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update

from sb3_alix.agent_setup import (
    announce_replay_refill,
    bootstrapped_target,
    frame_replay_warning_silenced,
    record_updates,
    use_frame_replay,
    with_encoder_options,
)
from sb3_alix.buffers import ready_to_sample
from sb3_alix.layers import regularization
from sb3_alix.saving import AtomicSave
from sb3_alix.schedules import parse_schedule
from sb3_alix.td3_alix.policies import CnnPolicy, TD3ALIXPolicy, clipped_noisy_action, preset_choices


class TD3ALIX(AtomicSave, OffPolicyAlgorithm):
    """DrQ-v2's DDPG with n-step returns and an A-LIX encoder (Cetin et al. 2022, appendix D table 6).

    Defaults are the paper's DMC medium settings in SB3 units (agent steps; 1 step = 2 frames).

    :param learning_rate: Adam lr of actor, critic and encoder (1e-4; 8e-5 for humanoid).
    :param buffer_size: replay capacity in transitions (1M; 100k for quadruped_run).
    :param learning_starts: uniform random actions before this many agent steps (2000 = DrQ-v2's
        4000 seed frames); the first update follows agent step ``learning_starts + train_freq``
        (SB3's loop; the released code's first one follows step 2000: see docs/td3_alix.md).
    :param batch_size: 256 (512 for walker_run).
    :param tau: EMA rate of the critic target (0.01).
    :param gamma: discount (0.99).
    :param train_freq: agent steps between updates (2: DrQ-v2's ``update_every_steps``).
    :param gradient_steps: updates per ``train_freq`` (1).
    :param n_steps: n-step returns (3; 1 for walker_run).
    :param obs_frame_stack: frames stacked in each observation by the env (3), so that the replay
        buffer stores each frame once. (Not rl-zoo3's ``frame_stack``, which adds a VecFrameStack.)
    :param std_schedule: exploration std, e.g. ``"linear(1.0,0.1,500000)"`` (agent steps).
    :param std_clip: noise clip inside updates (0.3).
    :param regularizer: the encoder's regulariser (class default; see :mod:`sb3_alix.extractors`).
    :param lix_in_target: encode the TD target's ``next_obs`` with the regulariser active, as the
        released code does (``True``, default), or without it (``False``).
    :param nd_log_every: without an adaptive ``S`` (``td3_lix``, ``drqv2``, ``td3_noaug``) ND is only
        logged: measure it on every ``nd_log_every``-th update (10; ``alix/nd`` is their mean).
        With ``S`` (``td3_alix``, ``drqv2_adaptive``) every update measures it to step ``S``.
    :param precision: ``"float32"`` (default) or ``"bf16"``: the encoder's conv stack under a bfloat16
        autocast, float32 weights, heads, losses, ND and ``S`` (:mod:`sb3_alix.fast_path`).
    :param channels_last: the encoder convolves in channels-last memory format.

    The replay buffer (default :class:`~sb3_alix.buffers.FrameStackNStepReplayBuffer`) gets
    ``tail_windows`` from the A-LIX preset unless ``replay_buffer_kwargs`` sets it: ``False`` for
    ``released`` (the released code starts no n-step window in an episode's last ``n - 1``
    transitions), ``True`` otherwise (SB3's n-step sampling).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy}
    policy: TD3ALIXPolicy
    default_regularizer: ClassVar[str] = "alix"
    action_space_type: ClassVar[type[spaces.Space]] = spaces.Box

    def __init__(
        self,
        policy: str | type[TD3ALIXPolicy] = "CnnPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 2000,
        batch_size: int = 256,
        tau: float = 0.01,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 2,
        gradient_steps: int = 1,
        n_steps: int = 3,
        obs_frame_stack: int = 3,
        std_schedule: str | float = "linear(1.0,0.1,500000)",
        std_clip: float = 0.3,
        regularizer: str | None = None,
        lix_in_target: bool = True,
        nd_log_every: int = 10,
        precision: str = "float32",
        channels_last: bool = False,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if not (isinstance(nd_log_every, int) and nd_log_every >= 1):
            raise ValueError(f"nd_log_every must be a positive int, got {nd_log_every!r}")
        policy_kwargs = with_encoder_options(
            policy_kwargs, self.default_regularizer, regularizer, precision, channels_last
        )
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            support_multi_env=True,
            supported_action_spaces=(self.action_space_type,),
        )
        self.obs_frame_stack = obs_frame_stack
        self.std_schedule = std_schedule
        self.std_clip = std_clip
        self.lix_in_target = lix_in_target
        self.nd_log_every = nd_log_every
        parse_schedule(std_schedule)  # fail now on a bad spec, not at the first update
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        tail_windows = preset_choices(self.policy_kwargs["encoder_kwargs"])["tail_windows"]
        use_frame_replay(self, self.obs_frame_stack, tail_windows=tail_windows)
        with frame_replay_warning_silenced(self):
            super()._setup_model()
        self._std_at = parse_schedule(self.std_schedule)
        self.policy.exploration_std = self._std_at(self.num_timesteps)
        self._create_aliases()
        # one critic backward through the probe per update: the probe's count is the update count
        self.encoder.nd_probe.log_every = self.nd_log_every
        self.encoder.nd_probe.backward_passes = self._n_updates

    def _create_aliases(self) -> None:
        self.encoder = self.policy.encoder
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        # from the step counter: a resumed run (its policy just built) draws the same first action
        self.policy.exploration_std = self._std_at(self.num_timesteps)
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def _on_step(self) -> None:
        self.policy.exploration_std = self._std_at(self.num_timesteps)
        self.logger.record("rollout/exploration_std", self.policy.exploration_std)

    # ------------------------------------------------------------------------------------------
    # The critic maths, used by train() and by the diagnostics (sb3_alix.callbacks)
    # ------------------------------------------------------------------------------------------
    def q_values(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """Each Q head's ``(B, 1)`` values of ``actions`` from encoder ``features``."""
        return tuple(self.critic(features, actions))

    @th.no_grad()
    def td_target(self, data: ReplayBufferSamples, std: float | None = None) -> th.Tensor:
        """The n-step target ``R + (1 - d) gamma^m min_i Q'_i(s', a')`` ``(B, 1)`` of a replay sample:
        ``s'`` encoded by the online encoder (no target encoder; it regularises as its mode, or a
        :func:`~sb3_alix.layers.regularization` block around the call, says), ``a'`` the actor's
        action with DrQ-v2's clipped noise of ``std`` (default: the policy's exploration std now)."""
        std = self.policy.exploration_std if std is None else std
        discounts = data.discounts if data.discounts is not None else self.gamma
        next_features = self.policy.encode(data.next_observations)
        next_actions = clipped_noisy_action(self.actor(next_features), std, self.std_clip)
        next_q = th.min(*self.critic_target(next_features, next_actions))
        return bootstrapped_target(data.rewards, data.dones, discounts, next_q)

    @staticmethod
    def critic_loss(q_values: tuple[th.Tensor, ...], target: th.Tensor) -> th.Tensor:
        """DrQ-v2's critic loss: the sum over the heads of the mean squared TD errors."""
        q1, *others = q_values
        loss = F.mse_loss(q1, target)
        for q in others:
            loss = loss + F.mse_loss(q, target)
        return loss

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        if not ready_to_sample(self.replay_buffer):
            return  # no n-step window stored yet, e.g. a loaded model refilling a fresh buffer
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        std = self._std_at(self.num_timesteps)
        critic_losses, actor_losses, q_means = [], [], []
        target_regularization = None if self.lix_in_target else False
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)

            # critic (and encoder): n-step TD target from the online encoder, no target encoder
            features = self.policy.encode(data.observations)
            with regularization(self.encoder, target_regularization):
                target_q = self.td_target(data, std)
            q_heads = self.q_values(features, data.actions)
            critic_loss = self.critic_loss(q_heads, target_q)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()  # the encoder's NDProbe measures ND and steps S here
            self.critic.optimizer.step()

            # actor on detached features: its loss never reaches the encoder or S
            actions = clipped_noisy_action(self.actor(features.detach()), std, self.std_clip)
            actor_loss = -th.min(*self.critic(features.detach(), actions)).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            critic_losses.append(critic_loss.detach())
            actor_losses.append(actor_loss.detach())
            q_means.append(q_heads[0].detach().mean())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/actor_std", std)
        record_updates(
            self.logger, self.encoder, critic_loss=critic_losses, actor_loss=actor_losses, q_mean=q_means
        )

    def learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ):
        tb_log_name = tb_log_name or type(self).__name__
        announce_replay_refill(self, reset_num_timesteps)
        return super().learn(
            total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "encoder", "actor", "critic", "critic_target", "_std_at"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "actor.optimizer", "critic.optimizer"], []


class TD3LIX(TD3ALIX):
    """Ablation: LIX with a fixed radius (``encoder_kwargs.lix_shift`` pixels, default 1.25)."""

    default_regularizer = "lix"


class DrQV2(TD3ALIX):
    """DrQ-v2 (Yarats et al. 2021): random-shift augmentation of obs and next_obs, pad 4."""

    default_regularizer = "shift"


class DrQV2Adaptive(TD3ALIX):
    """Random shifts whose radius is tuned by the A-LIX dual objective on the final features' ND."""

    default_regularizer = "adaptive_shift"


class TD3NoAug(TD3ALIX):
    """The same agent with no regulariser: the paper's unstable baseline."""

    default_regularizer = "none"
