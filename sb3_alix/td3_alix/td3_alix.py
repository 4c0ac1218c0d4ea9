"""``TD3ALIX``: the paper's DMC agent (A-LIX in DrQ-v2's DDPG, paper section 5.1, appendix table 6).

The encoder's regulariser is a choice within the same agent; each has its own class (and so its
own rl-zoo3 key): :class:`TD3ALIX` (A-LIX, default), :class:`TD3LIX` (LIX with a fixed S),
:class:`DrQV2` (random shifts), :class:`DrQV2Adaptive` (random shifts with an A-LIX-tuned radius)
and :class:`TD3NoAug` (none).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples, Schedule

from sb3_alix.buffers import ready_to_sample
from sb3_alix.checks import BadArgument, check_int, check_number
from sb3_alix.common.log_keys import record_updates
from sb3_alix.common.off_policy import (
    ALIXOffPolicyAlgorithm,
    bootstrapped_target,
    polyak_average,
    summed_mse,
)
from sb3_alix.layers import regularization
from sb3_alix.recipes import Recipe
from sb3_alix.schedules import parse_schedule
from sb3_alix.td3_alix.policies import CnnPolicy, TD3ALIXPolicy, clipped_noisy_action


class TD3ALIX(ALIXOffPolicyAlgorithm):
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
    :param obs_frame_stack: frames stacked in each observation by the env (default: the env's, 3 for
        our DMC ids), so that the replay buffer stores each frame once. (Not rl-zoo3's ``frame_stack``,
        which adds a VecFrameStack.)
    :param std_schedule: exploration std, e.g. ``"linear(1.0,0.1,500000)"`` (agent steps).
    :param std_clip: noise clip inside updates (0.3).
    :param nd_log_every: without an adaptive ``S`` (``td3_lix``, ``drqv2``, ``td3_noaug``) ND is only
        logged: measure it on every ``nd_log_every``-th update (10; ``alix/nd`` is their mean).
        With ``S`` (``td3_alix``, ``drqv2_adaptive``) every update measures it to step ``S``.
    :param policy_kwargs: the policy's (:class:`~sb3_alix.td3_alix.policies.TD3ALIXPolicy`).
    :param regularizer: the encoder's regulariser (``None``: the class's; :mod:`sb3_alix.extractors`).
    :param lix_in_target: encode the TD target's ``next_obs`` with the regulariser active, as the
        released code does (``True``).
    :param precision: ``"float32"`` or ``"bf16"`` (the encoder's convs; :mod:`sb3_alix.fast_path`).
    :param channels_last: the encoder convolves in channels-last memory format.
    :param compile: ``torch.compile`` the networks, ND and the dual step (:mod:`sb3_alix.compiling`).
    :param replay_buffer_class: ``None``: :class:`~sb3_alix.buffers.FrameStackNStepReplayBuffer`.
    :param replay_buffer_kwargs: its kwargs beside the agent's (``n_steps``, ``gamma``, frame stack).
    :param stats_window_size, tensorboard_log, verbose, seed, device: SB3's.

    The preset's recipe (:mod:`sb3_alix.recipes`, ``policy_kwargs.encoder_kwargs.preset``) sets
    the critic's ``q_heads`` / ``q_head_init`` unless ``policy_kwargs`` does, and the replay buffer's
    ``tail_windows`` unless ``replay_buffer_kwargs`` does: ``released`` is the authors' code (its
    critic; no n-step window starts in an episode's last ``n - 1`` transitions), the other presets
    DrQ-v2's critic and SB3's n-step sampling.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy}
    policy: TD3ALIXPolicy
    default_regularizer: ClassVar[str] = "alix"
    action_space_type: ClassVar[type[spaces.Space]] = spaces.Box
    unsaved_attributes = ("encoder", "actor", "critic", "critic_target", "_std_at")
    saved_optimizers = ("actor.optimizer", "critic.optimizer")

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
        obs_frame_stack: int | None = None,
        std_schedule: str | float = "linear(1.0,0.1,500000)",
        std_clip: float = 0.3,
        nd_log_every: int = 10,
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
        try:
            parse_schedule(std_schedule)
        except ValueError as error:
            raise BadArgument(
                "std_schedule", std_schedule, f"a number or a schedule string ({error})"
            ) from None
        check_number("std_clip", std_clip, above=0)
        check_int("nd_log_every", nd_log_every, 1)
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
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
        self.std_schedule = std_schedule
        self.std_clip = std_clip
        self.nd_log_every = nd_log_every
        if _init_setup_model:
            self._setup_model()

    def _policy_options(self, recipe: Recipe) -> dict[str, Any]:
        return {"q_heads": recipe.q_heads, "q_head_init": recipe.q_head_init}

    def _setup_model(self) -> None:
        self._std_at = parse_schedule(self.std_schedule)
        super()._setup_model()
        self._update_exploration_std()

    def _create_aliases(self) -> None:
        self.encoder = self.policy.encoder
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    def _update_exploration_std(self) -> float:
        """The exploration std at the step counter now, set on the policy (acting) and returned (the
        updates' target noise): one schedule, read from the counter, so a resumed run draws the same."""
        self.policy.exploration_std = self._std_at(self.num_timesteps)
        return self.policy.exploration_std

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        self._update_exploration_std()
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def _on_step(self) -> None:
        self.logger.record("rollout/exploration_std", self._update_exploration_std())

    def _measures_nd(self) -> bool:
        # with S every update measures (each steps S); without, every nd_log_every-th one (for the log)
        return self.encoder.adaptive_shift is not None or (self._n_updates - 1) % self.nd_log_every == 0

    # ------------------------------------------------------------------------------------------
    # The critic maths (the diagnostics' critic protocol), used by train() and by the diagnostics
    # ------------------------------------------------------------------------------------------
    def outputs(self, features: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """Each Q head's ``(B, 1)`` values of ``actions`` from encoder ``features``."""
        return tuple(self.critic(features, actions))

    def q_values(self, outputs: tuple[th.Tensor, ...]) -> list[th.Tensor]:
        """Q of the stored actions, one ``(B, 1)`` tensor per head (the outputs are that)."""
        return list(outputs)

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
    def td_loss(outputs: tuple[th.Tensor, ...], target: th.Tensor) -> th.Tensor:
        """DrQ-v2's critic loss: the sum over the heads of the mean squared TD errors."""
        return summed_mse(outputs, target)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        if not ready_to_sample(self.replay_buffer):
            return  # no n-step window stored yet, e.g. a loaded model refilling a fresh buffer
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        std = self._update_exploration_std()  # the updates' target noise: the schedule now
        critic_losses, actor_losses, q_means = [], [], []
        target_regularization = None if self.lix_in_target else False
        for _ in range(gradient_steps):
            self._begin_update()
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)

            # critic (and encoder): n-step TD target from the online encoder, no target encoder
            features = self.policy.encode(data.observations)
            with regularization(self.encoder, target_regularization):
                target_q = self.td_target(data, std)
            q_heads = self.outputs(features, data.actions)
            critic_loss = self.td_loss(q_heads, target_q)
            self.critic.optimizer.zero_grad()
            self.encoder.nd_probe.measure_next(self._measures_nd())
            critic_loss.backward()
            self.encoder.dual_step()  # eq. 3: one Adam step of S on the ND this backward measured
            self.critic.optimizer.step()

            # actor on detached features: its loss never reaches the encoder or S
            actions = clipped_noisy_action(self.actor(features.detach()), std, self.std_clip)
            actor_loss = -th.min(*self.critic(features.detach(), actions)).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            polyak_average(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            critic_losses.append(critic_loss.detach())
            actor_losses.append(actor_loss.detach())
            q_means.append(q_heads[0].detach().mean())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/actor_std", std)
        record_updates(
            self.logger, self.encoder, critic_loss=critic_losses, actor_loss=actor_losses, q_mean=q_means
        )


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
