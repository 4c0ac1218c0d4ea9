"""``pixel-reach``: a cheap, numpy-drawn pixel task for fast end-to-end tests of pixel agents.

A point agent (red disc) moves on the square ``[-1, 1]^2`` towards a goal (green disc); both start
at uniform random positions in ``[-0.8, 0.8]^2``, so a policy must read the goal off the image.
The observation conventions are those of :class:`sb3_alix.envs.dmc.DMCPixelEnv`.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_alix.checks import check_bool, check_choice, check_int
from sb3_alix.envs.registration import FIXTURE_FRAME_STACK, FIXTURE_IMAGE_SIZE, SelfTruncatingMixin

# Discrete actions: stay, up (+y), down (-y), left (-x), right (+x).
DISCRETE_MOVES = np.array([[0, 0], [0, 1], [0, -1], [-1, 0], [1, 0]], dtype=np.float64)
LUMA = np.array([0.299, 0.587, 0.114])

ACTION_REPEAT = 1
"""Frames per agent step: every step draws one frame."""

REFERENCE_RETURNS: dict[str, dict[str, tuple[float, float]]] = {
    "pixel-reach": {"random": (11.3, 8.0), "scripted": (47.6, 1.7)},
    "pixel-reach-discrete": {"random": (10.5, 7.5), "scripted": (41.6, 2.8)},
}
"""Measured returns per env id and reference policy, ``(mean, std)`` over 200 episodes at the default
env kwargs: ``reset(seed=s)`` for ``s`` in 0-199, the action space seeded 0 once; ``random``: uniform
random actions, ``scripted``: :meth:`PixelReachEnv.scripted_action`."""


EPISODE_LENGTH = 50  # steps; the scores' range is [0, EPISODE_LENGTH] (sb3_alix.evaluation.score_ranges)


class PixelReachEnv(SelfTruncatingMixin, gym.Env[np.ndarray, np.ndarray]):
    """Reach a random goal from pixels (ids ``pixel-reach`` and ``pixel-reach-discrete``).

    * observation: ``Box(0, 255, (C * frame_stack, image_size, image_size), uint8)``, channel-first,
      ``C = 3`` (RGB) or ``1`` (``grayscale=True``); newest frame last; on ``reset`` the stack is
      the first frame repeated. The agent is drawn in the red channel and the goal in the green one
      (grayscale: luma 76 and 150, 226 where they overlap) on black, with anti-aliased edges.
    * action: ``Box(-1, 1, (2,), float32)``, the agent moves by ``0.15 * action`` (clipped to
      the square); or, with ``discrete=True``, ``Discrete(5)``: stay/up/down/left/right by 0.15.
    * reward: ``exp(-2 * distance)`` after the move, in ``(0, 1]``; episodes are truncated after
      ``episode_length`` steps (never terminated). info ``"state"``: agent and goal ``(x, y)``,
      float32.
    * seeding: ``reset(seed=s)`` reseeds the start and goal sampler; ``reset()`` continues it.

    Measured returns of uniform random actions and of :meth:`scripted_action` (greedy on the true
    state; the discrete agent can only get within 0.11 of the goal): :data:`REFERENCE_RETURNS`. The
    maximum is ``episode_length`` (50).

    :param discrete: 5 discrete actions instead of a 2-d continuous action.
    :param image_size: frame height and width (the DrQ-v2 encoder needs >= 15; 84 for DMC shapes).
    :param frame_stack: frames per observation.
    :param episode_length: steps per episode.
    :param grayscale: one luma channel per frame (Atari-like, e.g. with ``frame_stack=4``).
    :param random_goal: a new goal each episode; ``False`` keeps it at the centre (an easier task:
        the policy still has to find the agent in the image).
    :param render_mode: ``"rgb_array"`` (``render()`` returns the newest RGB frame, HWC) or ``None``;
        ``gym.make(..., render_mode="human")`` shows those frames in a window at ``render_fps``
        (gymnasium's ``HumanRendering``, which ``make`` adds).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    speed = 0.15
    agent_radius = 0.15
    goal_radius = 0.2
    start_range = 0.8
    reward_scale = 2.0

    @classmethod
    def check_options(
        cls,
        discrete: bool,
        image_size: int,
        frame_stack: int,
        episode_length: int,
        grayscale: bool,
        random_goal: bool,
        render_mode: str | None,
    ) -> None:
        """The constructor's checks (before anything is built)."""
        check_bool("discrete", discrete)
        check_int("image_size", image_size, 8)
        check_int("frame_stack", frame_stack, 1)
        check_int("episode_length", episode_length, 1)
        check_bool("grayscale", grayscale)
        check_bool("random_goal", random_goal)
        check_choice("render_mode", render_mode, cls.metadata["render_modes"], none=True)

    def __init__(
        self,
        discrete: bool = False,
        image_size: int = FIXTURE_IMAGE_SIZE,
        frame_stack: int = FIXTURE_FRAME_STACK,
        episode_length: int = EPISODE_LENGTH,
        grayscale: bool = False,
        random_goal: bool = True,
        render_mode: str | None = "rgb_array",
    ) -> None:
        self.check_options(
            discrete, image_size, frame_stack, episode_length, grayscale, random_goal, render_mode
        )
        self.discrete, self.grayscale, self.random_goal = discrete, grayscale, random_goal
        self.image_size, self.frame_stack, self.episode_length = image_size, frame_stack, episode_length
        self.max_episode_steps = episode_length
        self.render_mode = render_mode
        channels = 1 if grayscale else 3
        self.observation_space = gym.spaces.Box(
            0, 255, (channels * frame_stack, image_size, image_size), np.uint8
        )
        self.action_space = (
            gym.spaces.Discrete(len(DISCRETE_MOVES))
            if discrete
            else gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        )
        centres = (np.arange(image_size) + 0.5) / image_size * 2.0 - 1.0  # pixel centres, world units
        self._xs, self._ys = centres[None, :], centres[::-1, None]  # row 0 is the top (y = +1)
        self._agent = np.zeros(2)
        self._goal = np.zeros(2)
        self._steps = 0
        self._frames: deque[np.ndarray] = deque(maxlen=frame_stack)
        self._rgb: np.ndarray | None = None

    def _disc(self, centre: np.ndarray, radius: float) -> np.ndarray:
        distance = np.sqrt((self._xs - centre[0]) ** 2 + (self._ys - centre[1]) ** 2)
        return np.clip((radius - distance) * (self.image_size / 2.0) + 0.5, 0.0, 1.0)

    def _draw(self) -> None:
        rgb = np.zeros((self.image_size, self.image_size, 3))
        rgb[..., 0] = self._disc(self._agent, self.agent_radius)
        rgb[..., 1] = self._disc(self._goal, self.goal_radius)
        self._rgb = np.round(rgb * 255.0).astype(np.uint8)
        frame = (
            np.round(rgb @ LUMA * 255.0).astype(np.uint8)[None]
            if self.grayscale
            else self._rgb.transpose(2, 0, 1)
        )
        self._frames.append(np.ascontiguousarray(frame))

    def _state(self) -> np.ndarray:
        return np.concatenate([self._agent, self._goal]).astype(np.float32)

    def _observation(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._agent = self.np_random.uniform(-self.start_range, self.start_range, 2)
        self._goal = self.np_random.uniform(-self.start_range, self.start_range, 2) * self.random_goal
        self._steps = 0
        self._draw()
        self._frames.extend([self._frames[-1]] * (self.frame_stack - 1))
        return self._observation(), {"state": self._state()}

    def step(self, action: np.ndarray | int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.discrete:
            move = DISCRETE_MOVES[int(action)]
        else:
            move = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self._agent = np.clip(self._agent + self.speed * move, -1.0, 1.0)
        self._steps += 1
        self._draw()
        reward = float(np.exp(-self.reward_scale * np.linalg.norm(self._agent - self._goal)))
        truncated = self._steps >= self.episode_length
        return self._observation(), reward, False, truncated, {"state": self._state()}

    def snapshot(self) -> dict[str, Any]:
        """The episode in progress and the env's random state (see :mod:`sb3_alix.runs.run_state`)."""
        return {
            "agent": self._agent.copy(),
            "goal": self._goal.copy(),
            "steps": self._steps,
            "frames": [frame.copy() for frame in self._frames],
            "rgb": None if self._rgb is None else self._rgb.copy(),
            "np_random": self.np_random.bit_generator.state,
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        self._agent, self._goal = snapshot["agent"].copy(), snapshot["goal"].copy()
        self._steps = snapshot["steps"]
        self._frames.clear()
        self._frames.extend(frame.copy() for frame in snapshot["frames"])
        self._rgb = None if snapshot["rgb"] is None else snapshot["rgb"].copy()
        self.np_random.bit_generator.state = snapshot["np_random"]

    def scripted_action(self, state: np.ndarray) -> np.ndarray | int:
        """The greedy action towards the goal, from the true ``info["state"]`` (a reference policy)."""
        delta = np.asarray(state[2:4], np.float64) - np.asarray(state[0:2], np.float64)
        if not self.discrete:
            return np.clip(delta / self.speed, -1.0, 1.0).astype(np.float32)
        axis = int(np.argmax(np.abs(delta)))
        if abs(delta[axis]) <= self.speed / 2:
            return 0
        return (4 if delta[0] > 0 else 3) if axis == 0 else (1 if delta[1] > 0 else 2)

    def render(self) -> np.ndarray | None:
        """The newest frame as ``(image_size, image_size, 3)`` RGB uint8, or ``None`` without render_mode."""
        if self.render_mode is None or self._rgb is None:
            return None
        return self._rgb.copy()
