"""A loaded model continuing without its replay buffer (SB3's ``load`` then
``learn(n, reset_num_timesteps=False)``): updates wait until the fresh buffer can serve a batch, then
resume, and the user is told once."""

import gymnasium as gym
import pytest
from helpers import dqn_env, small_dqn, small_td3, time_limit

from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.td3_alix import TD3ALIX

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

NOTICE = "updates wait"


def continue_without_buffer(model, cls, env, path, steps):
    """Train ``model`` a little, save it (no buffer), load it and continue ``steps`` steps; returns the
    loaded model and its update count at load."""
    model.learn(100)
    model.save(path)
    loaded = cls.load(path, env=env, verbose=1)
    assert loaded.replay_buffer.size() == 0 and loaded.num_timesteps == 100 > loaded.learning_starts
    updates = loaded._n_updates
    with time_limit(60):
        loaded.learn(steps, reset_num_timesteps=False)
    assert loaded.num_timesteps == 100 + steps
    return loaded, updates


def test_td3_alix_continues_without_its_buffer(tmp_path, capsys):
    model = small_td3()  # preset "released": tail_windows=False, n_steps=3
    assert model.replay_buffer.tail_windows is False
    loaded, updates = continue_without_buffer(model, TD3ALIX, gym.make("pixel-reach"), tmp_path / "m", 20)
    # train() after every 2 steps: at 2 stored transitions no 3-step window exists; the 9 later calls update
    assert loaded._n_updates == updates + 9
    assert capsys.readouterr().out.count(NOTICE) == 1


@pytest.mark.parametrize("prioritized_replay", [True, False])
def test_dqn_alix_continues_without_its_buffer(tmp_path, capsys, prioritized_replay):
    """With tail_windows=False (the default True samples from the first stored transition on)."""
    model = small_dqn(prioritized_replay=prioritized_replay, replay_buffer_kwargs=dict(tail_windows=False))
    buffer_class = (
        PrioritizedFrameStackNStepReplayBuffer if prioritized_replay else FrameStackNStepReplayBuffer
    )
    assert type(model.replay_buffer) is buffer_class
    loaded, updates = continue_without_buffer(model, DQNALIX, dqn_env(), tmp_path / "m", 10)
    # train() after every step, 2 updates each: from the third stored transition on (8 calls)
    assert loaded._n_updates == updates + 16
    assert capsys.readouterr().out.count(NOTICE) == 1


def test_no_notice_when_the_buffer_is_loaded_too(tmp_path, capsys):
    model = small_td3()
    model.learn(100)
    model.save(tmp_path / "m")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = TD3ALIX.load(tmp_path / "m", env=gym.make("pixel-reach"), verbose=1)
    loaded.load_replay_buffer(tmp_path / "buffer")
    updates = loaded._n_updates
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded._n_updates == updates + 5
    assert NOTICE not in capsys.readouterr().out
