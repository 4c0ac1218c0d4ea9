"""``ALIXOffPolicyAlgorithm``: the base of our pixel agents (TD3ALIX, DQNALIX and their variants).

It owns what the agents share, so that each keeps only its maths and its ``train()``: the encoder
options merged into ``policy_kwargs``, the checks of every argument (SB3's own included), the recipe
of the preset read once (:mod:`sb3_alix.recipes`), the frame-deduplicating n-step replay with
the env's frame stack (built at its first use, so that a loaded model that only acts allocates none),
``learn``, the explicit dual step of ``S``, the A-LIX logging, the save lists and ``load`` (which refuses
a zip another class saved).
Our agents implement the diagnostics' critic protocol (:class:`sb3_alix.diagnostics.Critic`) under its
names, so the callbacks measure them directly.
"""

from __future__ import annotations

import abc
import contextlib
import io
import json
import pathlib
import warnings
import zipfile
from collections.abc import Iterable, Iterator
from typing import Any, ClassVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule, TrainFrequencyUnit
from stable_baselines3.common.utils import get_device

from sb3_alix.buffers import FrameStackNStepReplayBuffer, ready_to_sample
from sb3_alix.checks import (
    MAX_SEED,
    BadArgument,
    check_bool,
    check_choice,
    check_int,
    check_kwargs,
    check_number,
    is_int,
    is_number,
    require,
)
from sb3_alix.common.policies import ALIXPolicy
from sb3_alix.compiling import check_compile
from sb3_alix.extractors import REGULARIZERS, ALIXCnn
from sb3_alix.fast_path import PRECISIONS
from sb3_alix.recipes import Recipe, recipe
from sb3_alix.saving import AtomicSave

__all__ = ["ALIXOffPolicyAlgorithm", "bootstrapped_target", "merge_options", "polyak_average", "summed_mse"]

# replay buffer arguments SB3's ``_setup_model`` passes itself
SB3_BUFFER_ARGUMENTS = frozenset({"buffer_size", "n_envs", "optimize_memory_usage"})
# what ``replay_buffer`` holds while SB3's load sets the model up (it builds a buffer where none is set)
_NOT_YET = "built at first use"


def bootstrapped_target(
    rewards: th.Tensor, dones: th.Tensor, discounts: th.Tensor | float, next_value: th.Tensor
) -> th.Tensor:
    """The n-step TD target ``R + (1 - d) * gamma^m * V(s')`` (paper section 2, eq. 1 with n-step returns).

    :param rewards: ``(B, 1)`` n-step discounted reward sums; :param dones: ``(B, 1)`` 1 where the window
        ends in a termination; :param discounts: ``(B, 1)`` ``gamma^m`` of each window (or one float);
    :param next_value: ``(B, 1)`` values of the next state, or ``(B, N)`` / ``(1, N)`` atoms (C51).
    """
    return rewards + (1 - dones) * discounts * next_value


def summed_mse(q_heads: tuple[th.Tensor, ...] | list[th.Tensor], target: th.Tensor) -> th.Tensor:
    """The sum over the Q heads of their mean squared TD errors: DrQ-v2's (and SB3 TD3's) critic loss;
    SB3 SAC's is half of it."""
    q1, *others = q_heads
    loss = F.mse_loss(q1, target)
    for q in others:
        loss = loss + F.mse_loss(q, target)
    return loss


def polyak_average(params: Iterable[th.Tensor], target_params: Iterable[th.Tensor], tau: float) -> None:
    """SB3's ``polyak_update`` with its arithmetic (``target * (1 - tau)``, then ``+ tau * param``, in
    place) in two foreach ops instead of two ops per tensor (on a GPU, ~30 launches fewer per update)."""
    params, targets = list(params), list(target_params)
    if len(params) != len(targets):
        raise ValueError(f"polyak_average: {len(params)} parameters for {len(targets)} target parameters")
    with th.no_grad():
        th._foreach_mul_(targets, 1 - tau)
        th._foreach_add_(targets, params, alpha=tau)


def check_train_freq(train_freq: Any) -> None:
    """``train_freq``: agent steps between updates, or SB3's ``(count, unit)`` pair."""
    units = tuple(unit.value for unit in TrainFrequencyUnit)
    count, unit = (
        train_freq if isinstance(train_freq, tuple) and len(train_freq) == 2 else (train_freq, "step")
    )
    require(
        is_int(count) and count >= 1 and unit in units,
        "train_freq",
        train_freq,
        f"an int >= 1, or a pair (an int >= 1, one of {', '.join(map(repr, units))})",
    )


def saved_by(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """The class that saved the SB3 model zip at ``path`` (``saved_by`` in its data, which
    :class:`~sb3_alix.saving.AtomicSave` records); ``""`` where its data has none (another library's
    zip), ``None`` where it is no SB3 zip (SB3's load says what is wrong with it)."""
    file = open_path(path, "r", suffix="zip")
    start = file.tell()
    try:
        with zipfile.ZipFile(file) as archive:
            return json.loads(archive.read("data")).get("saved_by", "")
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError):
        return None  # SB3's load says what is wrong with it
    finally:
        if file is path:
            file.seek(start)
        else:
            file.close()


def merge_options(options: dict[str, Any] | None, given: dict[str, Any], path: str) -> dict[str, Any]:
    """A copy of ``options`` (e.g. ``policy_kwargs``) with ``given`` set; a different value already in
    ``options`` is an error naming both (``path``: the options' name), not silently overridden."""
    require(options is None or isinstance(options, dict), path, options, "a dict")
    merged = dict(options or {})
    for key, value in given.items():
        if key in merged and merged[key] != value:
            raise ValueError(f"{key} = {value!r} conflicts with {path}.{key} = {merged[key]!r}")
        merged[key] = value
    return merged


class ALIXOffPolicyAlgorithm(AtomicSave, OffPolicyAlgorithm):
    """Base of our agents. A subclass's constructor lists every argument with its default, checks its
    own first (plain code, before anything is built), passes the base's below on by name to
    ``super().__init__`` (which checks them, nested kwargs included, before SB3 builds anything), sets
    its own attributes and then calls ``_setup_model``.

    :param obs_frame_stack: frames per observation, each stored once by the replay buffer; ``None``:
        the env's (its ``frame_stack`` attribute, or gymnasium's ``FrameStackObservation``
        ``stack_size``). Given, it must match what the env states.
    :param regularizer: the encoder's regulariser; ``None``: the class's (:mod:`sb3_alix.extractors`).
    :param lix_in_target: encode the TD target's next observations with the regulariser active, as the
        released code does (``True``), or without it.
    :param precision: ``"float32"`` or ``"bf16"``: the encoder's conv stack under a bfloat16
        autocast, float32 weights, heads, losses, ND and ``S`` (:mod:`sb3_alix.fast_path`).
    :param channels_last: the encoder convolves in channels-last memory format.
    :param compile: compile the encoders' conv stacks, the heads, ND and the dual step with
        ``torch.compile`` (inductor; on CUDA replaying CUDA graphs), and step Adam fused; the losses and
        the rest of the update stay eager (:mod:`sb3_alix.compiling`). Refused in one line where inductor
        cannot run on the device.
    :param replay_buffer_class: ``None``: :class:`~sb3_alix.buffers.FrameStackNStepReplayBuffer` (DQNALIX:
        its prioritised variant), with the agent's ``n_steps``, ``gamma``, frame stack and the recipe's
        ``tail_windows``, updated by ``replay_buffer_kwargs``.
    :param stats_window_size, tensorboard_log, verbose, seed, device: SB3's.
    """

    default_regularizer: ClassVar[str]
    action_space_type: ClassVar[type[spaces.Space]]
    # attributes that alias parts of the policy, and other attributes rebuilt by _setup_model
    unsaved_attributes: ClassVar[tuple[str, ...]] = ("encoder",)
    # the optimizers saved beside the policy
    saved_optimizers: ClassVar[tuple[str, ...]]
    encoder: ALIXCnn

    def __init__(
        self,
        *,
        policy: str | type[ALIXPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule,
        buffer_size: int,
        learning_starts: int,
        batch_size: int,
        tau: float,
        gamma: float,
        train_freq: int | tuple[int, str],
        gradient_steps: int,
        n_steps: int,
        obs_frame_stack: int | None,
        policy_kwargs: dict[str, Any] | None,
        regularizer: str | None,
        lix_in_target: bool,
        precision: str,
        channels_last: bool,
        compile: bool,
        replay_buffer_class: type[ReplayBuffer] | None,
        replay_buffer_kwargs: dict[str, Any] | None,
        stats_window_size: int,
        tensorboard_log: str | None,
        verbose: int,
        seed: int | None,
        device: th.device | str,
    ) -> None:
        require(
            callable(learning_rate) or (is_number(learning_rate) and learning_rate > 0),
            "learning_rate",
            learning_rate,
            "a number > 0 or a schedule (callable)",
        )
        check_int("buffer_size", buffer_size, 1)
        check_int("learning_starts", learning_starts, 0)
        in_buffer = f"an int in [1, buffer_size = {buffer_size}]"
        require(is_int(batch_size) and 1 <= batch_size <= buffer_size, "batch_size", batch_size, in_buffer)
        check_number("tau", tau, high=1, above=0)
        check_number("gamma", gamma, 0, 1)
        check_train_freq(train_freq)
        every = "an int >= 1, or -1 (as many as the env steps collected)"
        require(
            is_int(gradient_steps) and (gradient_steps >= 1 or gradient_steps == -1),
            "gradient_steps",
            gradient_steps,
            every,
        )
        check_int("n_steps", n_steps, 1)
        check_int("obs_frame_stack", obs_frame_stack, 1, none=True)  # None: the env's
        check_choice("regularizer", regularizer, REGULARIZERS, none=True)  # None: the class's
        check_bool("lix_in_target", lix_in_target)
        check_bool("channels_last", channels_last)
        check_bool("compile", compile)
        check_choice("precision", precision, PRECISIONS)
        check_int("stats_window_size", stats_window_size, 1)
        check_int("verbose", verbose, 0, 2)
        check_int("seed", seed, 0, MAX_SEED, none=True)
        if compile:
            check_compile(get_device(device))
        policy_kwargs = self._merged_policy_kwargs(
            policy_kwargs, regularizer, precision, channels_last, compile
        )
        self._check_policy(policy, policy_kwargs)
        self._check_replay(replay_buffer_class, replay_buffer_kwargs, buffer_size)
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
            seed=None if seed is None else int(seed),  # a numpy int: random.seed takes Python's only
            sde_support=False,
            support_multi_env=True,
            supported_action_spaces=(self.action_space_type,),
        )
        self.obs_frame_stack = obs_frame_stack
        self.lix_in_target = lix_in_target
        self.compile = compile

    def _merged_policy_kwargs(
        self,
        policy_kwargs: dict[str, Any] | None,
        regularizer: str | None,
        precision: str,
        channels_last: bool,
        compile: bool,
    ) -> dict[str, Any]:
        """``policy_kwargs`` with the agent's encoder options in ``encoder_kwargs`` (the fast path only
        when asked, so a float32 run's kwargs are what they always were) and, with ``compile``, fused Adam."""
        policy_kwargs = merge_options(policy_kwargs, {}, "policy_kwargs")
        given = {"regularizer": regularizer, "precision": precision, "channels_last": channels_last}
        given = {k: v for k, v in given.items() if v not in (None, "float32", False)}
        encoder_kwargs = merge_options(
            policy_kwargs.get("encoder_kwargs"), given, "policy_kwargs.encoder_kwargs"
        )
        encoder_kwargs.setdefault("regularizer", self.default_regularizer)
        policy_kwargs["encoder_kwargs"] = encoder_kwargs
        if compile and policy_kwargs.get("optimizer_class", th.optim.Adam) in (th.optim.Adam, th.optim.AdamW):
            # one fused kernel per optimizer step, not a dozen ops per parameter (unless the user chose)
            policy_kwargs["optimizer_kwargs"] = {
                "fused": True,
                **(policy_kwargs.get("optimizer_kwargs") or {}),
            }
        return policy_kwargs

    def _check_policy(self, policy: str | type, policy_kwargs: dict[str, Any]) -> None:
        """``policy``: an alias or a policy class; ours get ``policy_kwargs`` checked by their
        ``check_options`` (the encoder's inside)."""
        aliases = ", ".join(map(repr, self.policy_aliases))
        policy_cls = self.policy_aliases.get(policy, policy) if isinstance(policy, str) else policy
        require(
            isinstance(policy_cls, type) and issubclass(policy_cls, BasePolicy),
            "policy",
            policy,
            f"one of {aliases}, or a policy class",
        )
        if issubclass(policy_cls, ALIXPolicy):
            check_kwargs(policy_kwargs, policy_cls, policy_cls.check_options, "policy_kwargs")

    def _check_replay(
        self, buffer_class: type[ReplayBuffer] | None, kwargs: dict[str, Any] | None, buffer_size: int
    ) -> None:
        """``replay_buffer_kwargs`` leave out what SB3 passes itself; ours are checked by the buffer's
        ``check_options``."""
        require(
            buffer_class is None
            or (isinstance(buffer_class, type) and issubclass(buffer_class, ReplayBuffer)),
            "replay_buffer_class",
            buffer_class,
            "a ReplayBuffer subclass, or None (the agent's)",
        )
        require(kwargs is None or isinstance(kwargs, dict), "replay_buffer_kwargs", kwargs, "a dict or None")
        for name in SB3_BUFFER_ARGUMENTS:
            require(
                name not in (kwargs or {}),
                f"replay_buffer_kwargs.{name}",
                (kwargs or {}).get(name),
                "left out: the agent sets it (use the agent's own argument)",
            )
        buffer_class = buffer_class or self.default_buffer_class()
        if issubclass(buffer_class, FrameStackNStepReplayBuffer):
            fixed = {"buffer_size": buffer_size, "n_envs": 1, "optimize_memory_usage": False}
            check_kwargs(
                kwargs or {}, buffer_class, buffer_class.check_options, "replay_buffer_kwargs", fixed
            )

    def default_buffer_class(self) -> type[FrameStackNStepReplayBuffer]:
        """The replay buffer the agent builds unless ``replay_buffer_class`` names one."""
        return FrameStackNStepReplayBuffer

    # ------------------------------------------------------------------------------------------
    # Setup
    # ------------------------------------------------------------------------------------------
    @property
    def recipe(self) -> Recipe:
        """The recipe of the encoder's preset (its ``preset``, else its architecture's default)."""
        encoder_kwargs = self.policy_kwargs["encoder_kwargs"]
        return recipe(
            encoder_kwargs.get("preset"), encoder_kwargs.get("arch", self.policy_class.default_arch)
        )

    def _setup_model(self) -> None:
        space = self.observation_space
        if not (isinstance(space, spaces.Box) and len(space.shape) == 3 and space.dtype == np.uint8):
            raise BadArgument(
                "env.observation_space",
                space,
                f"a uint8 image Box (C, H, W) of stacked frames: {type(self).__name__} learns from pixels",
            )
        self.obs_frame_stack = self._frame_stack()
        self.policy_kwargs = {**self._policy_options(self.recipe), **self.policy_kwargs}
        if (
            self.replay_buffer_class is None
        ):  # ours, with the agent's n-step returns (SB3 sets them up for its own only)
            self.replay_buffer_class = self.default_buffer_class()
            self.replay_buffer_kwargs = {
                "n_steps": self.n_steps,
                "gamma": self.gamma,
                "frame_stack": self.obs_frame_stack,
                "tail_windows": self.recipe.tail_windows,
                **self._replay_options(),
                **self.replay_buffer_kwargs,
            }
        with self._frame_replay_warning_silenced():
            super()._setup_model()
        self._create_aliases()
        if self.compile:
            self.policy.compile_networks()

    @property
    def replay_buffer(self) -> ReplayBuffer | None:
        """The replay buffer, built at its first use: with the model (SB3's ``_setup_model`` asks for it),
        but for a model built by :meth:`load` only when it learns (or is asked here), with its saved
        ``buffer_size``. A loaded model that only acts allocates none (the 1M DMC transitions of training
        need ~21 GB)."""
        if self._replay_buffer is None:
            self._replay_buffer = self.replay_buffer_class(
                self.buffer_size,
                self.observation_space,
                self.action_space,
                device=self.device,
                n_envs=self.n_envs,
                optimize_memory_usage=self.optimize_memory_usage,
                **self.replay_buffer_kwargs,
            )
        return self._replay_buffer

    @replay_buffer.setter
    def replay_buffer(self, buffer: ReplayBuffer | None) -> None:
        self._replay_buffer = buffer

    def _policy_options(self, recipe: Recipe) -> dict[str, Any]:
        """``policy_kwargs`` the recipe implies unless given."""
        return {}

    def _replay_options(self) -> dict[str, Any]:
        """The agent's own defaults of its replay buffer's kwargs."""
        return {}

    @abc.abstractmethod
    def _create_aliases(self) -> None:
        """Name the policy's networks on the agent (``encoder`` and the agent's own)."""

    def _frame_stack(self) -> int:
        """The frames per observation: what the env states (``obs_frame_stack``, if given, must agree)."""
        stated = None
        for name in ("frame_stack", "stack_size"):
            if self.env is not None and self.env.has_attr(name):
                stated = int(self.env.get_attr(name, indices=[0])[0])
                break
        if self.obs_frame_stack is None and stated is None:
            raise ValueError(
                "obs_frame_stack = None: the env states no frame stack (no frame_stack or stack_size "
                "attribute); pass obs_frame_stack, the frames stacked in each channel-first uint8 image "
                f"observation (this env's: {self.observation_space})"
            )
        if self.obs_frame_stack is not None and stated is not None and self.obs_frame_stack != stated:
            raise ValueError(
                f"obs_frame_stack = {self.obs_frame_stack}: the env stacks {stated} frames per observation; "
                "leave obs_frame_stack out (the env's is used) or make them agree"
            )
        return self.obs_frame_stack if stated is None else stated

    @contextlib.contextmanager
    def _frame_replay_warning_silenced(self) -> Iterator[None]:
        """SB3's ``_setup_model`` warns that it sets up no n-step returns for a custom buffer; ours
        computes them itself, so that warning is dropped for our buffers only."""
        with warnings.catch_warnings():
            if issubclass(self.replay_buffer_class, FrameStackNStepReplayBuffer):
                warnings.filterwarnings("ignore", message=".*n_steps.*is ignored")
            yield

    # ------------------------------------------------------------------------------------------
    # Updates
    # ------------------------------------------------------------------------------------------
    def _measures_nd(self) -> bool:
        """Whether the next critic backward measures ND (every one by default: each steps ``S``)."""
        return True

    def _begin_update(self) -> None:
        """Called before each gradient step: with ``compile`` on CUDA, tells the CUDA graphs a new
        iteration begins (the previous update's graph outputs may be overwritten)."""
        if self.compile and self.device.type == "cuda":
            th.compiler.cudagraph_mark_step_begin()

    def learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ):
        self._announce_replay_refill(reset_num_timesteps)
        return super().learn(
            total_timesteps,
            callback,
            log_interval,
            tb_log_name or type(self).__name__,
            reset_num_timesteps,
            progress_bar,
        )

    def _announce_replay_refill(self, reset_num_timesteps: bool) -> None:
        """Say once that updates wait for the replay to refill: a loaded model continued (past
        ``learning_starts``) without its buffer trains only once the buffer can serve a batch."""
        continuing = not reset_num_timesteps and self.num_timesteps > self.learning_starts
        if self.verbose >= 1 and continuing and not ready_to_sample(self.replay_buffer):
            print(
                f"{type(self).__name__}: the replay buffer holds no sampleable transition (a loaded "
                "model continuing without its buffer?): updates wait until it can serve a batch"
            )

    # ------------------------------------------------------------------------------------------
    # The critic protocol of the diagnostics (sb3_alix.diagnostics.Critic)
    # ------------------------------------------------------------------------------------------
    @property
    def module(self) -> th.nn.Module:
        """Every network of the agent: its policy."""
        return self.policy

    def target_values(self, target: th.Tensor) -> th.Tensor:
        """The scalar target ``(B, 1)`` of :meth:`td_target`'s target (default: the target itself)."""
        return target

    # ------------------------------------------------------------------------------------------
    # Saving
    # ------------------------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> ALIXOffPolicyAlgorithm:
        """SB3's ``load``, for zips this class saved (:func:`saved_by`). The model's replay buffer is built
        at its first use (:attr:`replay_buffer`)."""
        saver = saved_by(path)
        if saver == "":
            raise ValueError(
                f"{path} was not saved by an sb3-alix agent (its data names none): load it with its own class"
            )
        if saver not in (None, cls.__name__):
            raise ValueError(f"{path} was saved by {saver}, not by {cls.__name__}: load it with {saver}.load")
        model = super().load(
            path,
            env,
            device,
            custom_objects,
            print_system_info,
            force_reset,
            _replay_buffer=_NOT_YET,
            **kwargs,
        )
        model.replay_buffer = None
        return model

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_replay_buffer", *self.unsaved_attributes]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", *self.saved_optimizers], []
