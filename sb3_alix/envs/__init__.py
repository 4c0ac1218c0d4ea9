"""Pixel environments for A-LIX: DeepMind Control tasks, Atari 100k games and cheap numpy fixtures.

Importing this package registers the gymnasium ids (cheaply: dm_control and ale-py are imported by
``gym.make``):

* ``dmc-<domain>-<task>`` for every task of ``dm_control.suite.ALL_TASKS`` (underscores become
  hyphens: ``dmc-cheetah-run``, ``dmc-finger-turn-easy``, ``dmc-ball-in-cup-catch``,
  ``dmc-humanoid-CMU-run``) plus ``dmc-reach-duplo``; see :class:`sb3_alix.envs.dmc.DMCPixelEnv`.
  The paper's task groups: :data:`PAPER_MEDIUM_TASKS`, :data:`PAPER_HARD_TASKS` and (not in the paper)
  :data:`EASY_TASKS`.
* ``atari100k-<game>`` for the 26 games of the Atari 100k benchmark (:data:`ATARI100K_TASKS`); see
  :func:`sb3_alix.envs.atari.make_atari100k`.
* ``pixel-reach`` and ``pixel-reach-discrete``; see :class:`sb3_alix.envs.fixtures.PixelReachEnv`.

Common observation rule: a channel-first ``uint8`` stack of the last ``frame_stack`` frames, newest
frame last (channels ``[-C:]``); after ``reset`` every slot holds the first frame. Episodes end by
truncation (``truncated=True, terminated=False``) at the env's own time limit, which
``env.spec.max_episode_steps`` reports; no ``TimeLimit`` wrapper is added.

All of them but ``dmc-reach-duplo`` take part in env snapshots (:mod:`sb3_alix.envs.snapshots`): a run
resumed from a checkpoint continues their episodes in progress.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sb3_alix.envs.fixtures import PixelReachEnv
from sb3_alix.envs.registration import (
    ATARI100K_TASKS,
    DMC_SUITE_TASKS,
    DMC_TASKS,
    EASY_TASKS,
    FIXTURE_TASKS,
    PAPER_HARD_TASKS,
    PAPER_MEDIUM_TASKS,
    SB3_ALIX_ENV_IDS,
    check_env_id,
    dmc_env_id,
    register_envs,
)

register_envs()


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id, **kwargs)`` after :func:`check_env_id` (an unknown id names the closest ones)."""
    return gym.make(check_env_id(env_id), **kwargs)


__all__ = [
    "ATARI100K_TASKS",
    "DMC_SUITE_TASKS",
    "DMC_TASKS",
    "EASY_TASKS",
    "FIXTURE_TASKS",
    "PAPER_HARD_TASKS",
    "PAPER_MEDIUM_TASKS",
    "SB3_ALIX_ENV_IDS",
    "PixelReachEnv",
    "check_env_id",
    "dmc_env_id",
    "make_env",
    "register_envs",
]
