"""TD3ALIX and its baseline variants: structure, short real runs, save/load."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TD3_SMALL, small_td3
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.buffers import FrameStackNStepReplayBuffer
from sb3_alix.layers import LIX, RandomShift
from sb3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug

VARIANTS = [TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug]


def test_drqv2_layout():
    model = small_td3()
    policy = model.policy
    critic_params = {id(p) for g in model.critic.optimizer.param_groups for p in g["params"]}
    actor_params = {id(p) for g in model.actor.optimizer.param_groups for p in g["params"]}
    encoder_params = {id(p) for p in model.encoder.parameters()}
    assert encoder_params <= critic_params and not encoder_params & actor_params
    assert {id(p) for p in model.actor.parameters()} == actor_params
    assert policy.critic_target.trunk is not policy.critic.trunk
    assert not any(p.requires_grad for p in policy.critic_target.parameters())
    # S is a buffer, never an optimised parameter
    assert "S" in dict(model.encoder.adaptive_shift.named_buffers())
    # separate trunks of the DrQ-v2 widths
    assert model.actor.trunk[0].out_features == 50 and model.critic.head_layers()[0].in_features == 50 + 2


def test_replay_is_frame_deduplicating_n_step():
    model = small_td3()
    assert isinstance(model.replay_buffer, FrameStackNStepReplayBuffer)
    assert model.replay_buffer.n_steps == 3


def test_actor_loss_never_reaches_encoder_or_s():
    model = small_td3()
    model.learn(100)
    s_before = model.encoder.adaptive_shift.S.clone()
    model.policy.set_training_mode(True)
    data = model.replay_buffer.sample(8)
    features = model.policy.encode(data.observations)
    model.encoder.zero_grad(set_to_none=True)
    actions = model.actor(features.detach())
    (-th.min(*model.critic(features.detach(), actions)).mean()).backward()
    assert all(p.grad is None for p in model.encoder.parameters())
    assert th.equal(model.encoder.adaptive_shift.S, s_before)


def test_critic_interface_by_hand():
    """td_target / outputs / q_values / td_loss (what train() and the diagnostics use) against numpy:
    with std 0 the target action is the actor's mean."""
    model = small_td3(n_steps=3)
    model.learn(80)
    model.policy.set_training_mode(False)
    data = model.replay_buffer.sample(8)
    with th.no_grad():
        target = model.td_target(data, std=0.0).numpy()
        next_features = model.policy.encode(data.next_observations)
        next_q = th.cat(model.critic_target(next_features, model.actor(next_features)), 1).numpy()
        features = model.policy.encode(data.observations)
        outputs = model.outputs(features, data.actions)
        q1, q2 = model.q_values(outputs)
        assert all(q is o for q, o in zip((q1, q2), outputs, strict=True))
        loss = model.td_loss(outputs, th.as_tensor(target)).item()
        assert th.equal(model.target_values(th.as_tensor(target)), th.as_tensor(target))
    r, d, g = (t.numpy() for t in (data.rewards, data.dones, data.discounts))
    assert np.allclose(g, 0.99**3) and (d == 0).all()  # mid-episode 3-step windows (50-step episodes)
    np.testing.assert_allclose(target, r + (1 - d) * g * next_q.min(1, keepdims=True), rtol=1e-5)
    expected = np.mean((q1.numpy() - target) ** 2) + np.mean((q2.numpy() - target) ** 2)
    assert loss == pytest.approx(expected, rel=1e-5)


def test_critic_update_moves_s_and_target_is_an_ema():
    model = small_td3(tau=0.5)
    model.learn(100)
    s_before = model.encoder.adaptive_shift.S.item()
    online = [p.clone() for p in model.critic.parameters()]
    target = [p.clone() for p in model.critic_target.parameters()]
    th.manual_seed(1)
    model.train(gradient_steps=1, batch_size=16)
    assert model.encoder.adaptive_shift.S.item() != s_before
    new_online = list(model.critic.parameters())
    for t_old, t_new, o_new in zip(target, model.critic_target.parameters(), new_online, strict=True):
        assert th.allclose(t_new, 0.5 * t_old + 0.5 * o_new, atol=1e-6)
    assert any(not th.equal(a, b) for a, b in zip(online, new_online, strict=True))


@pytest.mark.parametrize("lix_in_target", [True, False])
def test_target_encoding_switch(lix_in_target, monkeypatch):
    """The TD target's next_obs encoding runs with LIX active (released code) or without."""
    model = small_td3(TD3LIX, lix_in_target=lix_in_target)
    model.learn(80)
    seen = []
    layer = next(m for m in model.encoder.modules() if isinstance(m, LIX))
    original = LIX.forward

    def spy(self, z):
        if not th.is_grad_enabled():
            seen.append(self.active)
        return original(self, z)

    monkeypatch.setattr(LIX, "forward", spy)
    model.train(gradient_steps=1, batch_size=8)
    assert seen and all(active == lix_in_target for active in seen)
    assert layer.override is None  # restored after the update


def test_exploration_std_follows_schedule():
    model = small_td3(std_schedule="linear(1.0,0.1,100)")
    model.learn(50)
    assert model.policy.exploration_std == pytest.approx(1.0 - 0.9 * 0.5, abs=0.01)
    model.learn(100, reset_num_timesteps=False)
    assert model.policy.exploration_std == pytest.approx(0.1)


@pytest.mark.parametrize("cls", VARIANTS, ids=[c.__name__ for c in VARIANTS])
def test_each_variant_runs_on_fixture(cls):
    model = small_td3(cls)
    model.learn(200)
    assert model.encoder.regularizer == cls.default_regularizer
    assert model._n_updates > 0
    assert (model.encoder.adaptive_shift is not None) == (cls in (TD3ALIX, DrQV2Adaptive))
    if cls is DrQV2:
        assert any(isinstance(m, RandomShift) for m in model.encoder.modules())


@pytest.mark.parametrize("cls", VARIANTS, ids=[c.__name__ for c in VARIANTS])
def test_each_variant_runs_on_real_dmc(cls):
    env = gym.make("dmc-cheetah-run", fast_render=True)
    model = cls(
        "CnnPolicy",
        env,
        buffer_size=1000,
        learning_starts=100,
        batch_size=8,
        seed=0,
        policy_kwargs=dict(hidden_dim=64),
    )
    model.learn(200)
    assert model.num_timesteps == 200 and model._n_updates == 50
    assert model.replay_buffer.size() > 0
    if model.encoder.adaptive_shift is not None:
        assert np.isfinite(model.encoder.adaptive_shift.S.item())


def test_save_load_round_trip_and_identical_continuation(tmp_path):
    model = small_td3()
    model.learn(150)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = TD3ALIX.load(tmp_path / "model", env=gym.make("pixel-reach"))
    loaded.load_replay_buffer(tmp_path / "buffer")

    obs = model.observation_space.sample()[None]
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    for name in ("S", "adam_m", "adam_v", "adam_steps"):
        assert th.equal(
            getattr(model.encoder.adaptive_shift, name), getattr(loaded.encoder.adaptive_shift, name)
        )
    for opt_name in ("actor", "critic"):
        a = getattr(model, opt_name).optimizer.state_dict()["state"]
        b = getattr(loaded, opt_name).optimizer.state_dict()["state"]
        assert a.keys() == b.keys()
        assert all(th.equal(a[k]["exp_avg_sq"], b[k]["exp_avg_sq"]) for k in a)
    assert loaded.num_timesteps == model.num_timesteps
    assert loaded.policy.exploration_std == model.policy.exploration_std

    # the same update from both gives the same parameters and the same S
    loaded.set_logger(configure(None, [""]))
    for m in (model, loaded):
        np.random.seed(3)
        th.manual_seed(3)
        m.train(gradient_steps=2, batch_size=16)
    for p, q in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(p, q)
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded.num_timesteps == 200


def test_bad_configurations_fail_clearly():
    with pytest.raises(AssertionError, match="only supports"):
        TD3ALIX("CnnPolicy", gym.make("pixel-reach-discrete"), **TD3_SMALL)
    with pytest.raises(
        ValueError, match=r"^regularizer = 'none' conflicts with policy_kwargs.encoder_kwargs"
    ):
        TD3ALIX(
            "CnnPolicy",
            gym.make("pixel-reach"),
            regularizer="none",
            policy_kwargs=dict(encoder_kwargs=dict(regularizer="alix")),
        )
    with pytest.raises(ValueError, match="linear"):
        TD3ALIX("CnnPolicy", gym.make("pixel-reach"), std_schedule="linear(1.0, 0.1)", **TD3_SMALL)
    with pytest.raises(ValueError, match=r"^env.observation_space = Box\(.*\): must be a uint8 image Box"):
        TD3ALIX("CnnPolicy", gym.make("Pendulum-v1"), obs_frame_stack=1, **TD3_SMALL)


@pytest.mark.parametrize(
    "fast_path",
    [
        pytest.param({}, id="float32"),
        pytest.param(
            dict(precision="bf16", channels_last=True),
            id="bf16",
            marks=[pytest.mark.slow, pytest.mark.native_bf16],
        ),
        pytest.param(dict(compile=True), id="compiled", marks=pytest.mark.slow),
    ],
)
def test_td3_alix_learns_the_fixture_task(fast_path, one_torch_thread):
    """pixel-reach with the goal at the centre: uniform random actions score 12.9 +- 4.6 and the
    scripted greedy policy 48.7 +- 0.6 (of 50). A-LIX must clearly beat random within 3000 steps,
    in float32, with the fast path and compiled: the mean over two seeds above 25. One seed is not enough:
    single runs scored 25.4-35.8 in float32 and 20.3-36.1 with the fast path (seeds 0-3)."""
    env_kwargs = dict(random_goal=False)
    scores = []
    for seed in (0, 1):
        model = TD3ALIX(
            "CnnPolicy",
            gym.make("pixel-reach", **env_kwargs),
            seed=seed,
            buffer_size=10_000,
            learning_starts=500,
            batch_size=32,
            train_freq=1,
            learning_rate=3e-4,
            std_schedule="linear(1.0,0.1,3000)",
            policy_kwargs=dict(hidden_dim=128),
            **fast_path,
        )
        model.learn(3000)
        eval_env = gym.make("pixel-reach", **env_kwargs)
        eval_env.reset(seed=100 + seed)  # the evaluation's start positions, fixed
        scores.append(evaluate_policy(model, eval_env, n_eval_episodes=10, warn=False)[0])
    assert np.mean(scores) > 25.0, f"TD3ALIX scored {scores} after 3000 steps (random 12.9, scripted 48.7)"
