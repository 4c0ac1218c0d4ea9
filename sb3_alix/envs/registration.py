"""Gymnasium ids of the sb3_alix tasks, their paper groupings, and id validation.

Registering imports neither dm_control nor MuJoCo: the suite's task list is spelled out here (a test
checks it against ``dm_control.suite.ALL_TASKS``) and the entry points are imported by ``gym.make``.

Time limits: the envs end their episodes themselves (dm_control's own time limit for DMC, a step
count for the fixtures) and report it as ``truncated=True``. The ids are therefore registered
*without* ``max_episode_steps``, so ``gym.make`` adds no ``TimeLimit`` that would fire on the same
step; instead every env fills ``env.spec.max_episode_steps`` with its real limit in agent steps
(:class:`SelfTruncatingMixin`), which is what SB3 (``TimeFeatureWrapper``) and rl-zoo3 read.
"""

from __future__ import annotations

import copy
import difflib
import re

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec

# dm_control.suite.ALL_TASKS (dm-control 1.0.52), as (domain, task).
DMC_SUITE_TASKS: tuple[tuple[str, str], ...] = (
    ("acrobot", "swingup"),
    ("acrobot", "swingup_sparse"),
    ("ball_in_cup", "catch"),
    ("cartpole", "balance"),
    ("cartpole", "balance_sparse"),
    ("cartpole", "swingup"),
    ("cartpole", "swingup_sparse"),
    ("cartpole", "two_poles"),
    ("cartpole", "three_poles"),
    ("cheetah", "run"),
    ("dog", "stand"),
    ("dog", "walk"),
    ("dog", "trot"),
    ("dog", "run"),
    ("dog", "fetch"),
    ("finger", "spin"),
    ("finger", "turn_easy"),
    ("finger", "turn_hard"),
    ("fish", "upright"),
    ("fish", "swim"),
    ("hopper", "stand"),
    ("hopper", "hop"),
    ("humanoid", "stand"),
    ("humanoid", "walk"),
    ("humanoid", "run"),
    ("humanoid", "run_pure_state"),
    ("humanoid_CMU", "stand"),
    ("humanoid_CMU", "walk"),
    ("humanoid_CMU", "run"),
    ("lqr", "lqr_2_1"),
    ("lqr", "lqr_6_2"),
    ("manipulator", "bring_ball"),
    ("manipulator", "bring_peg"),
    ("manipulator", "insert_ball"),
    ("manipulator", "insert_peg"),
    ("pendulum", "swingup"),
    ("point_mass", "easy"),
    ("point_mass", "hard"),
    ("quadruped", "walk"),
    ("quadruped", "run"),
    ("quadruped", "escape"),
    ("quadruped", "fetch"),
    ("reacher", "easy"),
    ("reacher", "hard"),
    ("stacker", "stack_2"),
    ("stacker", "stack_4"),
    ("swimmer", "swimmer6"),
    ("swimmer", "swimmer15"),
    ("walker", "stand"),
    ("walker", "walk"),
    ("walker", "run"),
)

# The manipulation task of the paper, built from dm_control.manipulation's reach_duplo_vision.
REACH_DUPLO = ("manipulation", "reach_duplo")
# DMCPixelEnv's defaults, DrQ-v2's conventions (here, where the ids' shapes are known: its module imports
# dm_control)
DMC_IMAGE_SIZE = 84
DMC_ACTION_REPEAT = 2  # agent step = 2 control steps (frames)
DMC_FRAME_STACK = 3
# the Atari factory's and the fixtures' defaults of their observations' shape
ATARI_SCREEN_SIZE = 84  # pixels, grayscale
ATARI_FRAME_STACK = 4
FIXTURE_IMAGE_SIZE = 32
FIXTURE_FRAME_STACK = 3


def dmc_env_id(domain: str, task: str) -> str:
    """``dmc-<domain>-<task>`` with underscores as hyphens, e.g. ``dmc-finger-turn-easy``."""
    return f"dmc-{domain}-{task}".replace("_", "-")


_DMC_KWARGS: dict[str, dict[str, str]] = {
    dmc_env_id(domain, task): {"domain": domain, "task": task} for domain, task in DMC_SUITE_TASKS
}
_DMC_KWARGS["dmc-reach-duplo"] = {"domain": REACH_DUPLO[0], "task": REACH_DUPLO[1]}

DMC_TASKS: list[str] = list(_DMC_KWARGS)
"""Every DMC pixel id: all of ``dm_control.suite.ALL_TASKS`` plus ``dmc-reach-duplo``."""


def _paper_ids(names: str) -> list[str]:
    # The paper's short names; its "cup_catch" is the suite's ball_in_cup domain.
    names = ["ball_in_cup_catch" if name == "cup_catch" else name for name in names.split()]
    return ["dmc-" + name.replace("_", "-") for name in names]


PAPER_MEDIUM_TASKS: list[str] = _paper_ids(
    "acrobot_swingup cartpole_swingup_sparse cheetah_run finger_turn_easy finger_turn_hard hopper_hop "
    "quadruped_run quadruped_walk reach_duplo reacher_easy reacher_hard walker_run"
)
PAPER_HARD_TASKS: list[str] = _paper_ids("humanoid_walk humanoid_stand humanoid_run")
EASY_TASKS: list[str] = _paper_ids(
    "cartpole_balance cartpole_balance_sparse cartpole_swingup cup_catch finger_spin hopper_stand "
    "pendulum_swingup walker_stand walker_walk"
)

_FIXTURE_KWARGS: dict[str, dict[str, bool]] = {
    "pixel-reach": {"discrete": False},
    "pixel-reach-discrete": {"discrete": True},
}
FIXTURE_TASKS: list[str] = list(_FIXTURE_KWARGS)
"""The cheap numpy pixel tasks of :mod:`sb3_alix.envs.fixtures`."""

# Paper appendix table "Full results for the Atari 100k benchmark": the 26 games, as ALE ROM names.
ATARI100K_GAMES: tuple[str, ...] = (
    "Alien",
    "Amidar",
    "Assault",
    "Asterix",
    "BankHeist",
    "BattleZone",
    "Boxing",
    "Breakout",
    "ChopperCommand",
    "CrazyClimber",
    "DemonAttack",
    "Freeway",
    "Frostbite",
    "Gopher",
    "Hero",
    "Jamesbond",
    "Kangaroo",
    "Krull",
    "KungFuMaster",
    "MsPacman",
    "Pong",
    "PrivateEye",
    "Qbert",
    "RoadRunner",
    "Seaquest",
    "UpNDown",
)


def atari100k_env_id(game: str) -> str:
    """``atari100k-<game>`` lower-case and hyphenated, e.g. ``MsPacman`` -> ``atari100k-ms-pacman``."""
    return "atari100k-" + re.sub(r"(?<!^)(?=[A-Z])", "-", game).lower()


_ATARI_KWARGS: dict[str, dict[str, str]] = {atari100k_env_id(g): {"game": g} for g in ATARI100K_GAMES}
ATARI100K_TASKS: list[str] = list(_ATARI_KWARGS)
"""The Atari 100k ids of :func:`sb3_alix.envs.atari.make_atari100k`."""

SB3_ALIX_ENV_IDS: list[str] = DMC_TASKS + FIXTURE_TASKS + ATARI100K_TASKS


def action_space_type(env_id: str) -> type[gym.spaces.Space] | None:
    """The action space class of an sb3_alix id, known without building the env (None: not ours)."""
    if env_id in _FIXTURE_KWARGS:
        return gym.spaces.Discrete if _FIXTURE_KWARGS[env_id]["discrete"] else gym.spaces.Box
    if env_id in _ATARI_KWARGS:
        return gym.spaces.Discrete
    return gym.spaces.Box if env_id in _DMC_KWARGS else None


def observation_shape(env_id: str, env_kwargs: dict | None = None) -> tuple[int, int, int] | None:
    """The ``(channels, H, W)`` observation shape ``gym.make(env_id, **env_kwargs)`` will have, known
    without building it (its constructor's defaults for the kwargs not given); ``None``: not ours.
    A test checks it against the built envs."""
    parts = _frames_of(env_id, env_kwargs or {})
    return None if parts is None else (parts[0] * parts[1], parts[2], parts[3])


def frame_shape(env_id: str, env_kwargs: dict | None = None) -> tuple[int, int, int] | None:
    """The ``(channels, H, W)`` of one frame of the stack (:func:`observation_shape`)."""
    parts = _frames_of(env_id, env_kwargs or {})
    return None if parts is None else parts[1:]


def _frames_of(env_id: str, env_kwargs: dict) -> tuple[int, int, int, int] | None:
    """``(frame_stack, channels, H, W)`` of an sb3_alix id's observations."""
    if env_id in _ATARI_KWARGS:  # grayscale frames
        size = env_kwargs.get("screen_size", ATARI_SCREEN_SIZE)
        return (env_kwargs.get("frame_stack", ATARI_FRAME_STACK), 1, size, size)
    if env_id in _FIXTURE_KWARGS:
        size = env_kwargs.get("image_size", FIXTURE_IMAGE_SIZE)
        channels = 1 if env_kwargs.get("grayscale", False) else 3
        return (env_kwargs.get("frame_stack", FIXTURE_FRAME_STACK), channels, size, size)
    if env_id in _DMC_KWARGS:
        size = env_kwargs.get("image_size", DMC_IMAGE_SIZE)
        return (env_kwargs.get("frame_stack", DMC_FRAME_STACK), 3, size, size)
    return None


def register_envs() -> None:
    """Register every sb3_alix id with gymnasium; ids already registered are left as they are."""
    entries = [(env_id, "sb3_alix.envs.dmc:DMCPixelEnv", kw) for env_id, kw in _DMC_KWARGS.items()]
    entries += [
        (env_id, "sb3_alix.envs.fixtures:PixelReachEnv", kw) for env_id, kw in _FIXTURE_KWARGS.items()
    ]
    entries += [(env_id, "sb3_alix.envs.atari:make_atari100k", kw) for env_id, kw in _ATARI_KWARGS.items()]
    for env_id, entry_point, kwargs in entries:
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, kwargs=kwargs)


def check_env_id(env_id: str) -> str:
    """Return ``env_id`` if gymnasium knows it, else raise ``ValueError`` naming the closest ids."""
    if env_id in gym.registry:
        return env_id
    ours = difflib.get_close_matches(env_id, SB3_ALIX_ENV_IDS, n=5, cutoff=0.6)
    others = [
        i for i in difflib.get_close_matches(env_id, list(gym.registry), n=5, cutoff=0.6) if i not in ours
    ]
    matches = (ours + others)[:5]
    hint = (
        f"closest valid ids: {', '.join(matches)}"
        if matches
        else "DMC ids look like 'dmc-cheetah-run' (see sb3_alix.envs.DMC_TASKS), Atari 100k ids like "
        f"'atari100k-pong' (sb3_alix.envs.ATARI100K_TASKS), fixtures are {', '.join(FIXTURE_TASKS)}"
    )
    raise ValueError(f"unknown environment id {env_id!r}; {hint}")


class SelfTruncatingMixin:
    """For envs that truncate episodes themselves: ``spec.max_episode_steps`` reports that limit.

    ``gym.make`` assigns ``env.unwrapped.spec`` after construction; this fills in the instance's
    ``max_episode_steps`` (agent steps, ``None`` for unlimited) so wrappers and SB3 see it, while the
    registered spec keeps ``None`` and no ``TimeLimit`` wrapper is added.
    """

    max_episode_steps: int | None = None
    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        if value is not None and value.max_episode_steps is None:
            value = copy.copy(value)
            value.max_episode_steps = self.max_episode_steps
        self._spec = value
