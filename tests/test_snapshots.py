"""The env snapshots' tables of third-party attributes hold on the live envs of every family: each class a
table names is in a built env and has every attribute named (a gymnasium, SB3, ale-py or dm_control
release that renames one fails here, naming it); a wrapper without one makes the snapshot ``None``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_alix.envs import atari, dmc, snapshots

TABLES = {  # owner: its table
    "sb3_alix.envs.snapshots": snapshots.SNAPSHOT_ATTRIBUTES,
    "sb3_alix.envs.atari": atari.SNAPSHOT_ATTRIBUTES,
    "sb3_alix.envs.dmc": dmc.SNAPSHOT_ATTRIBUTES,
}
FAMILIES = {  # env id: env kwargs (a TimeLimit on the fixture, life loss terminal: every table's class)
    "pixel-reach": dict(max_episode_steps=20),
    "dmc-cheetah-run": dict(fast_render=True, image_size=16),
    "atari100k-breakout": dict(terminal_on_life_loss=True),
}


def build(env_id: str, folder, wrapper_class: type[gym.Wrapper] | None = None) -> DummyVecEnv:
    """A family's env as train.py builds it (Monitor with a results file), a few steps into an episode."""
    env = make_vec_env(env_id, n_envs=1, seed=0, monitor_dir=str(folder), env_kwargs=FAMILIES[env_id],
                       wrapper_class=wrapper_class)  # fmt: skip
    env.reset()
    for _ in range(3):
        env.step(np.array([env.action_space.sample()]))
    return env


def live_objects(vec_env: DummyVecEnv) -> list[Any]:
    """The vec env, every layer of its envs, the Monitors' results writers and the DMC envs' dm_control env."""
    objects: list[Any] = [vec_env]
    for env in vec_env.envs:
        layer = env
        while True:
            objects += [layer, getattr(layer, "results_writer", None), getattr(layer, "dm_env", None)]
            if not isinstance(layer, gym.Wrapper):
                break
            layer = layer.env
    return [obj for obj in objects if obj is not None]


def missing_attributes(tables: dict[str, dict[type, tuple[str, ...]]], objects: list[Any]) -> list[str]:
    """``owner: Class.attribute`` for each attribute a table names that a live instance of its class lacks
    (and ``owner: Class`` for a class no live object is)."""
    missing = []
    for owner, table in tables.items():
        for cls, attributes in table.items():
            instances = [obj for obj in objects if isinstance(obj, cls)]
            if not instances:
                missing.append(f"{owner}: {cls.__qualname__} (no live object is one)")
            missing += [
                f"{owner}: {cls.__qualname__}.{name} (on a {type(obj).__qualname__})"
                for obj in instances
                for name in attributes
                if not hasattr(obj, name)
            ]
    return missing


@pytest.fixture(scope="module")
def envs(tmp_path_factory) -> dict[str, DummyVecEnv]:
    built = {env_id: build(env_id, tmp_path_factory.mktemp("monitor")) for env_id in FAMILIES}
    yield built
    for env in built.values():
        env.close()


def test_every_attribute_the_snapshots_read_is_on_the_live_envs(envs):
    objects = [obj for env in envs.values() for obj in live_objects(env)]
    assert missing_attributes(TABLES, objects) == []
    for env_id, env in envs.items():
        assert snapshots.env_snapshot(env) is not None, f"{env_id} takes no snapshot"


class RenamedTimeLimit(TimeLimit):
    """TimeLimit as a release that renames ``_elapsed_steps`` to ``_steps_taken`` would leave it."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env, max_episode_steps=20)
        self._steps_taken = self.__dict__.pop("_elapsed_steps")

    def step(self, action):
        self._steps_taken += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated or self._steps_taken >= self._max_episode_steps, info

    def reset(self, **kwargs):
        self._steps_taken = 0
        return self.env.reset(**kwargs)


def test_the_check_names_an_attribute_a_release_renamed(envs, tmp_path):
    """The same check, on the fixture built with that TimeLimit instead, names the class and attribute."""
    altered = build("pixel-reach", tmp_path, wrapper_class=RenamedTimeLimit)
    objects = [obj for env_id, env in envs.items() if env_id != "pixel-reach" for obj in live_objects(env)]
    assert missing_attributes(TABLES, objects + live_objects(altered)) == [
        "sb3_alix.envs.snapshots: TimeLimit._elapsed_steps (on a RenamedTimeLimit)"
    ]


def test_a_wrapper_without_an_attribute_takes_no_snapshot(tmp_path):
    """Rather than a snapshot without that state: the resumed run restarts the episode."""
    env = build("pixel-reach", tmp_path)
    assert snapshots.env_snapshot(env) is not None
    time_limit = env.envs[0].env
    assert isinstance(time_limit, TimeLimit)
    del time_limit._elapsed_steps
    assert snapshots.env_snapshot(env) is None


def test_a_dm_control_env_without_an_attribute_takes_no_snapshot(envs):
    dm_env = envs["dmc-cheetah-run"].envs[0].unwrapped.dm_env
    step_count = dm_env.__dict__.pop("_step_count")
    try:
        assert snapshots.env_snapshot(envs["dmc-cheetah-run"]) is None
    finally:
        dm_env._step_count = step_count
    assert snapshots.env_snapshot(envs["dmc-cheetah-run"]) is not None
