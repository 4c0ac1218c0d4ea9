"""``atari100k-<game>``: the Atari 100k protocol (paper table 7; docs/algorithm.md) on ale-py.

Built from gymnasium's and SB3's own wrappers, outermost last:

1. :class:`Atari100kEnv` (ALE's ``AtariEnv`` with an env snapshot) with ``frameskip=1``, the minimal
   action set, ``repeat_action_probability`` (sticky actions; 0 by default, as in the Atari 100k
   benchmark) and a cap of 108,000 frames per episode, which ALE reports as ``truncated=True``
   (27,000 agent steps);
2. ``gymnasium.wrappers.AtariPreprocessing``: up to 30 no-op starts, action repeat 4 with a max-pool
   of the last two frames, 84x84 grayscale, uint8;
3. ``stable_baselines3.common.atari_wrappers.EpisodicLifeEnv`` when ``terminal_on_life_loss``: a lost
   life is a terminal for the learner, and ``reset`` then continues the game with a no-op step;
4. ``stable_baselines3.common.atari_wrappers.ClipRewardEnv`` when ``clip_rewards``: rewards ``sign(r)``;
5. ``gymnasium.wrappers.FrameStackObservation(4, padding_type="reset")``: a channel-first uint8
   ``(4, 84, 84)`` stack, newest frame last, the reset frame repeated after ``reset`` (the rule
   :class:`~sb3_alix.buffers.FrameStackNStepReplayBuffer` relies on).

Its env snapshot (:mod:`sb3_alix.envs.snapshots`) holds the emulator with ALE's RNG, the no-op RNG and
the wrappers' lives, max-pool buffers and frame stack (:data:`SNAPSHOT_ATTRIBUTES`): a resumed run
continues its episodes.

Training uses the registered defaults (clipped rewards, life loss not terminal); evaluation uses
:data:`EVAL_KWARGS` (full games, unclipped scores): ``gym.make("atari100k-pong", **EVAL_KWARGS)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import ale_py
import gymnasium as gym
from ale_py.env import AtariEnv
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation
from stable_baselines3.common.atari_wrappers import ClipRewardEnv, EpisodicLifeEnv

from sb3_alix.checks import check_bool, check_choice, check_int, check_number
from sb3_alix.envs.registration import ATARI100K_GAMES, ATARI_FRAME_STACK, ATARI_SCREEN_SIZE

ACTION_REPEAT = 4
"""Paper table 7: action repetitions (1 agent step = 4 frames)."""

MAX_EPISODE_FRAMES = 108_000
"""Paper table 7: max episode frames (27,000 agent steps at action repeat 4)."""

EVAL_KWARGS: dict[str, bool] = {"clip_rewards": False, "terminal_on_life_loss": False}
"""Evaluation env: whole games (every life) and raw scores, as the paper reports them."""

SNAPSHOT_ATTRIBUTES: dict[type, tuple[str, ...]] = {
    AtariEnv: ("ale",),
    AtariPreprocessing: ("lives", "game_over", "obs_buffer"),
    EpisodicLifeEnv: ("lives", "was_real_done"),
    ClipRewardEnv: (),
    FrameStackObservation: ("obs_queue",),
}
"""What the Atari env snapshot reads: ALE's interface on the env, and the episode state of the wrappers
this module builds the env with (copied as they are)."""


class Atari100kEnv(AtariEnv):
    """ALE's ``AtariEnv`` that takes part in env snapshots (:mod:`sb3_alix.envs.snapshots`)."""

    snapshot_wrappers: ClassVar[dict[type, tuple[str, ...]]] = SNAPSHOT_ATTRIBUTES

    def snapshot(self) -> dict[str, Any]:
        """The emulator (with ALE's RNG, so sticky actions repeat) and the env's no-op RNG."""
        return {"ale": self.ale.cloneState(include_rng=True), "np_random": self.np_random.bit_generator.state}

    def restore(self, snapshot: dict[str, Any]) -> None:
        self.ale.restoreState(snapshot["ale"])
        self.np_random.bit_generator.state = snapshot["np_random"]


def make_atari100k(
    game: str,
    frame_skip: int = ACTION_REPEAT,
    screen_size: int = ATARI_SCREEN_SIZE,
    frame_stack: int = ATARI_FRAME_STACK,
    noop_max: int = 30,
    repeat_action_probability: float = 0.0,
    clip_rewards: bool = True,
    terminal_on_life_loss: bool = False,
    max_episode_frames: int = MAX_EPISODE_FRAMES,
    render_mode: str | None = None,
) -> gym.Env:
    """One Atari 100k env (module docstring; defaults are paper table 7's). The arguments are checked
    first (:func:`check_atari100k_options`, which a front end calls without building).

    :param game: ALE ROM name in CamelCase, one of :data:`~sb3_alix.envs.registration.ATARI100K_GAMES`.
    :param repeat_action_probability: sticky actions (0 = off; 0.25 = Machado et al.'s protocol).
    :param clip_rewards: train-time reward clipping to ``[-1, 1]`` (``sign``).
    :param terminal_on_life_loss: a lost life ends the learner's episode (not the game).
    :param max_episode_frames: emulator frames before truncation (108k).
    """
    check_choice("game", game, ATARI100K_GAMES)
    check_atari100k_options(
        frame_skip, screen_size, frame_stack, noop_max, repeat_action_probability, clip_rewards,
        terminal_on_life_loss, max_episode_frames, render_mode,
    )  # fmt: skip
    gym.register_envs(ale_py)
    env = gym.make(  # ALE's v5 env, as Atari100kEnv
        dataclasses.replace(gym.spec(f"ALE/{game}-v5"), entry_point=Atari100kEnv),
        frameskip=1,
        repeat_action_probability=repeat_action_probability,
        full_action_space=False,
        max_num_frames_per_episode=max_episode_frames,
        render_mode=render_mode,
    )
    env = AtariPreprocessing(
        env, noop_max=noop_max, frame_skip=frame_skip, screen_size=screen_size, grayscale_obs=True
    )
    if terminal_on_life_loss:
        env = EpisodicLifeEnv(env)
    if clip_rewards:
        env = ClipRewardEnv(env)
    return FrameStackObservation(env, frame_stack, padding_type="reset")


def check_atari100k_options(
    frame_skip: int,
    screen_size: int,
    frame_stack: int,
    noop_max: int,
    repeat_action_probability: float,
    clip_rewards: bool,
    terminal_on_life_loss: bool,
    max_episode_frames: int,
    render_mode: str | None,
) -> None:
    """:func:`make_atari100k`'s checks (before ALE loads anything)."""
    check_int("frame_skip", frame_skip, 1)
    check_int("screen_size", screen_size, 1)
    check_int("frame_stack", frame_stack, 1)
    check_int("noop_max", noop_max, 0)
    check_number("repeat_action_probability", repeat_action_probability, 0, 1)
    check_bool("clip_rewards", clip_rewards)
    check_bool("terminal_on_life_loss", terminal_on_life_loss)
    check_int("max_episode_frames", max_episode_frames, 1)
    check_choice("render_mode", render_mode, ("rgb_array", "human"), none=True)


make_atari100k.check_options = check_atari100k_options  # the front ends' check of its kwargs
