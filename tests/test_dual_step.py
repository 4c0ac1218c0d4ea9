"""Where ``S`` moves (issue 21): in our agents only through the dual step that ``train()`` calls after
the critic's backward; in a stock SB3 algorithm through the encoder's probe inside the backward, paused
per encoder. And the frame stack the replay buffer stores: the env's."""

import gymnasium as gym
import pytest
import torch as th
from helpers import TD3_QUICK
from stable_baselines3 import DQN, SAC

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix import DQNALIX, TD3ALIX, ALIXCnn
from sb3_alix.layers import AdaptiveShift

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

DUAL_STATE = ("S", "adam_m", "adam_v", "adam_steps")


def td3_alix(**kwargs) -> TD3ALIX:
    return TD3ALIX("CnnPolicy", gym.make("pixel-reach"), seed=0, **{**TD3_QUICK, **kwargs})


def dqn_alix(**kwargs) -> DQNALIX:
    env = gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4)
    return DQNALIX(
        "CnnPolicy", env, seed=0, **{"buffer_size": 600, "learning_starts": 20, "batch_size": 8, **kwargs}
    )


AGENTS = {"TD3ALIX": (td3_alix, 40), "DQNALIX": (dqn_alix, 25)}  # builder, learn() steps: 10 updates


def dual_state(shift: AdaptiveShift) -> list[th.Tensor]:
    return [getattr(shift, name).clone() for name in DUAL_STATE]


def assert_unchanged(shift: AdaptiveShift, before: list[th.Tensor]) -> None:
    for name, value in zip(DUAL_STATE, before, strict=True):
        assert th.equal(getattr(shift, name), value), f"{name} moved"


def backward_through(encoder: ALIXCnn, observations: th.Tensor) -> None:
    """A loss through ``encoder`` (train mode), back-propagated outside any ``train()``."""
    encoder.train()
    encoder.zero_grad(set_to_none=True)
    encoder(observations).pow(2).mean().backward()
    assert all(p.grad is not None for p in encoder.parameters())


@pytest.mark.parametrize("agent", AGENTS)
def test_agent_s_moves_only_in_train(agent):
    build, steps = AGENTS[agent]
    model = build()
    shift = model.encoder.adaptive_shift
    s0 = shift.S.clone()
    model.learn(steps)
    assert model._n_updates == 10
    assert not th.equal(shift.S, s0)
    assert shift.adam_steps.item() == model._n_updates  # one dual step per update

    before = dual_state(shift)
    probe = model.encoder.nd_probe
    assert probe.take_last_nd() is None  # train()'s dual step took the last update's ND
    backward_through(model.encoder, model.replay_buffer.sample(8).observations)
    assert probe.take_last_nd() is not None  # ND measured ...
    assert_unchanged(shift, before)  # ... and S and its Adam state untouched


@pytest.mark.parametrize("agent", AGENTS)
def test_agent_without_its_dual_step_keeps_s(agent, monkeypatch):
    """The critic's backward alone never moves S: with the encoder's dual_step a no-op, learn() trains
    the networks and leaves S and its Adam state as they were built."""
    build, steps = AGENTS[agent]
    model = build()
    monkeypatch.setattr(model.encoder, "dual_step", lambda: None)
    before = dual_state(model.encoder.adaptive_shift)
    weights = model.encoder.convs[0].weight.clone()
    model.learn(steps)
    assert model._n_updates == 10 and not th.equal(model.encoder.convs[0].weight, weights)
    assert_unchanged(model.encoder.adaptive_shift, before)


def sac_on_pixel_reach(**kwargs) -> tuple[SAC, ALIXCnn]:
    model = SAC("CnnPolicy", gym.make("pixel-reach"), **kwargs)
    return model, model.critic.features_extractor  # the extractor the critic loss trains


def dqn_on_pixel_reach(**kwargs) -> tuple[DQN, ALIXCnn]:
    env = gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4)
    model = DQN("CnnPolicy", env, train_freq=1, target_update_interval=10, **kwargs)
    return model, model.q_net.features_extractor


DROP_IN = {"SAC": sac_on_pixel_reach, "DQN": dqn_on_pixel_reach}


@pytest.mark.parametrize("algo", DROP_IN)
def test_drop_in_encoder_adapts_s_in_learn_and_pauses_per_encoder(algo):
    """ALIXCnn in stock SAC (pixel-reach) and DQN (pixel-reach-discrete): S adapts during learn() with
    no change to the algorithm; inside dual_steps_paused a backward measures ND and leaves S, outside
    the same backward steps it."""
    model, encoder = DROP_IN[algo](
        buffer_size=300,
        learning_starts=20,
        batch_size=8,
        policy_kwargs=dict(features_extractor_class=ALIXCnn, features_extractor_kwargs=dict(features_dim=32)),
        seed=0,
    )
    shift = encoder.adaptive_shift
    s0 = shift.S.clone()
    model.learn(40)
    assert not th.equal(shift.S, s0) and shift.adam_steps.item() > 0

    observations = th.as_tensor(model.replay_buffer.sample(8).observations)
    before = dual_state(shift)
    encoder.nd_probe.take_last_nd()
    with encoder.dual_steps_paused():
        backward_through(encoder, observations)
    assert encoder.nd_probe.take_last_nd() is not None
    assert_unchanged(shift, before)
    backward_through(encoder, observations)
    assert shift.adam_steps.item() == before[3].item() + 1


# ---------------------------------------------------------------- the frame stack: the env's
@pytest.mark.parametrize(
    "cls,env_id", [(TD3ALIX, "pixel-reach"), (DQNALIX, "pixel-reach-discrete")], ids=["TD3ALIX", "DQNALIX"]
)
def test_obs_frame_stack_is_read_from_the_env(cls, env_id):
    small = dict(buffer_size=100, batch_size=8)
    model = cls("CnnPolicy", gym.make(env_id, frame_stack=2), **small)
    assert model.obs_frame_stack == model.replay_buffer.frame_stack == 2
    assert cls("CnnPolicy", gym.make(env_id, frame_stack=2), obs_frame_stack=2, **small).obs_frame_stack == 2
    with pytest.raises(ValueError) as error:
        cls("CnnPolicy", gym.make(env_id, frame_stack=2), obs_frame_stack=3, **small)
    message = str(error.value)
    assert message.startswith("obs_frame_stack = 3: the env stacks 2 frames per observation")
    assert "\n" not in message
