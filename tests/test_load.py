"""Loading our agents (``ALIXOffPolicyAlgorithm.load``): the replay buffer is built at its first use, with
the saved ``buffer_size``, so a model that only acts allocates none; a zip another class saved is refused
in one line naming both classes."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from helpers import AGENT_TINY

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def fixture_env(cls: type) -> gym.Env:
    """A fixture env of ``cls``'s family (DQNALIX stacks 4 grayscale frames)."""
    if issubclass(cls, DQNALIX):
        return gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4)
    return gym.make("pixel-reach")


@pytest.mark.parametrize("cls", [TD3ALIX, DQNALIX])
def test_a_model_whose_replay_does_not_fit_in_memory_loads_and_acts(cls, tmp_path):
    """Saved with 10^12 transitions (the buffer's constructor refuses them), the model loads without an
    env (rl-zoo3's enjoy) and with one (its record_video) and acts as the saved one; its replay buffer
    is built, with the saved buffer_size, only when it is first used."""
    env = fixture_env(cls)
    model = cls("CnnPolicy", env, seed=0, **AGENT_TINY)
    model.buffer_size = 10**12
    model.save(tmp_path / "model.zip")
    obs, _ = env.reset(seed=1)
    for loaded in (cls.load(tmp_path / "model.zip"), cls.load(tmp_path / "model.zip", env=fixture_env(cls))):
        saved, got = model.policy.state_dict(), loaded.policy.state_dict()
        assert saved.keys() == got.keys() and all(torch.equal(saved[k], got[k]) for k in saved)
        assert np.array_equal(
            model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
        )
        with pytest.raises(MemoryError, match=r"\(buffer_size=1000000000000, "):
            loaded.replay_buffer  # noqa: B018  (its first use builds it)


@pytest.mark.parametrize("cls", [TD3ALIX, DQNALIX])
def test_a_model_loaded_to_act_then_trains_with_its_saved_buffer_size(cls, tmp_path):
    model = cls("CnnPolicy", fixture_env(cls), seed=0, **{**AGENT_TINY, "buffer_size": 300})
    model.save(tmp_path / "model.zip")
    loaded = cls.load(tmp_path / "model.zip")
    loaded.set_env(fixture_env(cls))
    loaded.learn(40)
    assert loaded.replay_buffer.buffer_size == 300 and loaded.replay_buffer.size() == 40
    assert loaded._n_updates > 0


def test_a_new_model_builds_its_replay_with_itself():
    """A model's constructor still builds (and so checks) its replay buffer."""
    with pytest.raises(MemoryError, match=r"\(buffer_size=1000000000000, "):
        TD3ALIX("CnnPolicy", fixture_env(TD3ALIX), **{**AGENT_TINY, "buffer_size": 10**12})


def test_each_class_loads_its_own_zips_and_refuses_the_others(tmp_path):
    paths = {}
    for key, cls in ALGORITHMS.items():
        paths[cls] = tmp_path / f"{key}.zip"
        cls("CnnPolicy", fixture_env(cls), seed=0, **AGENT_TINY).save(paths[cls])
    for saver, path in paths.items():
        for cls in ALGORITHMS.values():
            if cls is saver:
                assert type(cls.load(path)) is cls
                continue
            with pytest.raises(ValueError) as refused:
                cls.load(path)
            assert str(refused.value) == (
                f"{path} was saved by {saver.__name__}, not by {cls.__name__}: load it with {saver.__name__}.load"
            )


def test_the_zip_names_its_class_whatever_the_regularizer(tmp_path):
    """A td3_noaug run with A-LIX switched on (``-params regularizer:"'alix'"``) is TD3NoAug's, not
    TD3ALIX's (their saved data differ in nothing else); from a file object too."""
    file = io.BytesIO()
    TD3NoAug("CnnPolicy", fixture_env(TD3NoAug), seed=0, regularizer="alix", **AGENT_TINY).save(file)
    file.seek(0)
    with pytest.raises(ValueError, match="^<_io.BytesIO object at .*> was saved by TD3NoAug, not by TD3ALIX"):
        TD3ALIX.load(file)
    assert file.tell() == 0  # left where it was, for SB3's load
    loaded = TD3NoAug.load(file)
    assert loaded.encoder.regularizer == "alix"


def test_zips_not_of_our_classes_are_refused_in_one_line(tmp_path):
    """A zip without ``saved_by`` (another library's) is refused in one line; a file that is no zip is
    SB3's one-line error."""
    from stable_baselines3 import PPO

    PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64).save(tmp_path / "ppo.zip")
    with pytest.raises(
        ValueError, match=r"ppo.zip was not saved by an sb3-alix agent \(its data names none\)"
    ):
        TD3ALIX.load(tmp_path / "ppo.zip")
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="text.zip wasn't a zip-file$"):
        TD3ALIX.load(tmp_path / "text.zip")
