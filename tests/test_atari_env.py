"""``atari100k-<game>``: ids, the Atari 100k preprocessing protocol and its train/eval options."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.atari_wrappers import ClipRewardEnv, EpisodicLifeEnv

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.envs import check_env_id
from sb3_alix.envs.atari import EVAL_KWARGS, make_atari100k
from sb3_alix.envs.registration import ATARI100K_GAMES, ATARI100K_TASKS, atari100k_env_id


def _wrappers(env: gym.Env) -> list[type]:
    found = []
    while isinstance(env, gym.Wrapper):
        found.append(type(env))
        env = env.env
    return found


def test_ids_for_the_26_games():
    assert len(ATARI100K_GAMES) == 26 and len(set(ATARI100K_TASKS)) == 26
    assert atari100k_env_id("MsPacman") == "atari100k-ms-pacman"
    assert atari100k_env_id("UpNDown") == "atari100k-up-n-down"
    assert atari100k_env_id("KungFuMaster") == "atari100k-kung-fu-master"
    for env_id in ATARI100K_TASKS:
        assert check_env_id(env_id) == env_id
    with pytest.raises(ValueError, match="atari100k-pong"):
        check_env_id("atari100k-pongg")
    with pytest.raises(ValueError) as refused:
        make_atari100k("Pongg")
    assert (refused.value.name, refused.value.value) == (
        "game",
        "Pongg",
    ) and "'Pong'" in refused.value.allowed


def test_observation_stack_and_frame_skip():
    env = gym.make("atari100k-pong")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (4, 84, 84) and env.observation_space.dtype == np.uint8
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    assert all(np.array_equal(obs[i], obs[-1]) for i in range(4))  # reset stack: first frame repeated
    ale = env.unwrapped.ale
    assert ale.getFloat("repeat_action_probability") == 0.0  # sticky actions off by default
    frame = ale.getEpisodeFrameNumber()
    for _ in range(5):
        next_obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(next_obs[:-1], obs[1:])  # newest frame last
        obs = next_obs
    assert ale.getEpisodeFrameNumber() - frame == 5 * 4  # action repeat 4
    env.close()


def test_train_and_eval_wrappers_and_sticky_option():
    train = gym.make("atari100k-breakout", terminal_on_life_loss=True)
    assert ClipRewardEnv in _wrappers(train) and EpisodicLifeEnv in _wrappers(train)
    evaluation = gym.make("atari100k-breakout", **EVAL_KWARGS)
    assert ClipRewardEnv not in _wrappers(evaluation) and EpisodicLifeEnv not in _wrappers(evaluation)
    sticky = gym.make("atari100k-pong", repeat_action_probability=0.25)
    assert sticky.unwrapped.ale.getFloat("repeat_action_probability") == pytest.approx(0.25)
    with pytest.raises(ValueError, match="repeat_action_probability"):
        make_atari100k("Pong", repeat_action_probability=1.5)
    for env in (train, evaluation, sticky):
        env.close()


def test_frame_cap_is_a_truncation():
    env = gym.make("atari100k-pong", max_episode_frames=400)
    env.reset(seed=0)
    terminated = truncated = False
    steps = 0
    while not (terminated or truncated) and steps < 200:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
    assert truncated and not terminated and steps <= 100
    env.close()


def test_life_loss_is_terminal_for_training_only():
    env = gym.make("atari100k-breakout", terminal_on_life_loss=True)
    env.reset(seed=0)
    ale = env.unwrapped.ale
    lives = ale.lives()
    for _ in range(2000):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    assert terminated and 0 < ale.lives() < lives  # a life lost, the game goes on
    frame = ale.getEpisodeFrameNumber()
    obs, _ = env.reset()
    assert ale.getEpisodeFrameNumber() > frame  # reset continued the game
    assert all(np.array_equal(obs[i], obs[-1]) for i in range(4))
    env.close()
