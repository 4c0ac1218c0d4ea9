"""ALIXLoggingCallback: stock SB3 algorithms with ALIXCnn get A-LIX's ``alix/S`` and ``alix/nd`` in
TensorBoard, the critic's encoder under ``alix/``, other trained encoders under their module path."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN, SAC, TD3
from stable_baselines3.common.logger import Logger
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix import TD3ALIX, ALIXCnn, ALIXLoggingCallback
from sb3_alix.common.log_keys import record_updates
from sb3_alix.recipes import PRESETS

EPISODE = 25  # steps per fixture episode: the logs are dumped at 25 and 50, training starts at 25


def stock(cls, env_id, policy_kwargs=None, **kwargs):
    policy_kwargs = dict(features_extractor_class=ALIXCnn, net_arch=[32], **(policy_kwargs or {}))
    return cls(
        "CnnPolicy",
        gym.make(env_id, episode_length=EPISODE),
        seed=0,
        buffer_size=200,
        learning_starts=EPISODE,
        batch_size=8,
        policy_kwargs=policy_kwargs,
        **kwargs,
    )


@pytest.mark.parametrize(
    "cls, env_id, kwargs, prefixes",
    [
        (SAC, "pixel-reach", {}, ["alix", "alix/actor"]),
        (DQN, "pixel-reach-discrete", dict(train_freq=1), ["alix"]),
    ],
)
def test_stock_algorithm_writes_s_and_nd_to_tensorboard(
    cls, env_id, kwargs, prefixes, tmp_path, one_torch_thread
):
    model = stock(cls, env_id, tensorboard_log=str(tmp_path), **kwargs)
    model.learn(2 * EPISODE, callback=ALIXLoggingCallback(), log_interval=1)
    (run,) = tmp_path.iterdir()
    events = EventAccumulator(str(run)).Reload()
    logged = {tag for tag in events.Tags()["scalars"] if tag.startswith("alix")}
    assert logged == {f"{prefix}/{key}" for prefix in prefixes for key in ("S", "nd")}  # no target nets
    for tag in logged:
        (event,) = events.Scalars(tag)  # in the dump at 50 only: nothing trained before the one at 25
        assert event.step == 2 * EPISODE and np.isfinite(event.value), tag
    for prefix in prefixes:
        assert events.Scalars(f"{prefix}/S")[0].value != pytest.approx(
            PRESETS["released"].shift.initial_shift
        )
        assert events.Scalars(f"{prefix}/nd")[0].value > 0


@pytest.mark.parametrize(
    "cls, policy_kwargs, expected",
    [
        (SAC, {}, {"alix": "critic", "alix/actor": "actor", "alix/critic_target": "critic_target"}),
        (SAC, dict(share_features_extractor=True), {"alix": "critic", "alix/critic_target": "critic_target"}),
        (TD3, {}, {"alix": "critic", "alix/actor": "actor", "alix/actor_target": "actor_target",
                   "alix/critic_target": "critic_target"}),
        (DQN, {}, {"alix": "q_net", "alix/q_net_target": "q_net_target"}),
    ],
)  # fmt: skip
def test_every_encoder_has_a_prefix_the_critics_alix(cls, policy_kwargs, expected):
    env_id = "pixel-reach-discrete" if cls is DQN else "pixel-reach"
    model = stock(cls, env_id, policy_kwargs)
    callback = ALIXLoggingCallback()
    callback.init_callback(model)
    assert callback.encoders == {
        prefix: getattr(model.policy, name).features_extractor for prefix, name in expected.items()
    }


def test_an_encoder_without_adaptive_s_logs_nd_only(one_torch_thread):
    lix = dict(features_extractor_kwargs=dict(regularizer="lix"))
    model = stock(DQN, "pixel-reach-discrete", lix, train_freq=1)
    model.set_logger(Logger(None, []))
    model.learn(EPISODE + 2, callback=ALIXLoggingCallback())  # two updates, recorded after each
    logged = model.logger.name_to_value
    assert np.isfinite(logged["alix/nd"]) and "alix/S" not in logged


def test_our_agents_log_s_and_nd_themselves():
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("pixel-reach"),
        buffer_size=200,
        batch_size=16,
        policy_kwargs=dict(hidden_dim=32),
    )
    callback = ALIXLoggingCallback()
    callback.init_callback(model)
    assert callback.critic is model and callback.encoders == {}  # its train() records alix/S, alix/nd


def test_record_updates_logs_the_tables_keys():
    space = gym.make("pixel-reach").observation_space
    encoder = ALIXCnn(space, features_dim=8).train()
    obs = th.randint(0, 256, (4, *space.shape), dtype=th.uint8)
    nd = []
    for _ in range(2):
        encoder(obs).square().sum().backward()
        nd.append(encoder.nd_probe.last_nd.item())
    logger = Logger(None, [])
    record_updates(logger, encoder, "alix/actor", loss=[th.tensor(1.0), th.tensor(3.0)])
    assert logger.name_to_value == {
        "train/loss": 2.0,
        "alix/actor/nd": pytest.approx(np.mean(nd)),  # the mean since the last record
        "alix/actor/S": encoder.adaptive_shift.S.item(),
    }
    assert encoder.nd_probe.pop_mean_nd() is None
