"""DQNALIX / DER: the Rainbow components one by one, prioritised replay, real runs, save/load."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import dqn_env, small_dqn
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch import nn

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.dqn_alix import DER, DQNALIX, NoisyLinear, categorical_projection, dueling_combine
from sb3_alix.evaluation.atari_scores import (
    PAPER_ALIX_HNS_MEAN,
    PAPER_ALIX_HNS_MEDIAN,
    PAPER_ALIX_SCORES,
    hns_mean_median,
    human_normalized,
)
from sb3_alix.layers import ALIX

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def test_categorical_projection_hand_worked():
    support = th.tensor([-1.0, 0.0, 1.0])
    probs = th.tensor([[0.2, 0.5, 0.3]] * 3)
    rewards = th.tensor([[0.5], [0.5], [5.0]])
    dones = th.tensor([[0.0], [1.0], [0.0]])
    target = categorical_projection(probs, rewards, th.tensor([[0.5]] * 3), dones, support)
    # row 0: Tz = 0.5 + 0.5 z = [0, 0.5, 1]: atom 1 gets 0.2 + 0.5/2, atom 2 gets 0.5/2 + 0.3
    # row 1 (done): Tz = 0.5 everywhere, split half-half between 0 and 1; row 2: clipped to v_max
    expected = th.tensor([[0.0, 0.45, 0.55], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]])
    th.testing.assert_close(target, expected)
    th.testing.assert_close(target.sum(-1), th.ones(3))


def test_noisy_linear_resamples_in_train_and_is_mean_in_eval():
    th.manual_seed(0)
    layer = NoisyLinear(6, 4, sigma0=0.1)
    assert th.allclose(layer.weight_sigma, th.full((4, 6), 0.1 / 6**0.5))
    x = th.randn(3, 6)
    layer.train()
    y1 = layer(x)
    th.testing.assert_close(layer(x), y1)  # same noise until reset_noise
    layer.reset_noise()
    assert not th.allclose(layer(x), y1)
    layer.eval()
    mean = nn.functional.linear(x, layer.weight_mu, layer.bias_mu)
    th.testing.assert_close(layer(x), mean)
    layer.reset_noise()
    th.testing.assert_close(layer(x), mean)


def test_noisy_acting_and_deterministic_prediction():
    model = small_dqn()
    obs, _ = dqn_env().reset(seed=0)
    heads = [m for m in model.q_net.head.modules() if isinstance(m, NoisyLinear)]
    assert len(heads) == 4  # dueling: two streams of two noisy layers
    greedy = [model.predict(obs, deterministic=True)[0] for _ in range(5)]
    assert len(set(np.asarray(greedy).tolist())) == 1
    eps_before = heads[0].eps_in.clone()
    model.predict(obs, deterministic=False)
    assert not th.equal(heads[0].eps_in, eps_before)  # fresh noise per action selection
    assert not model.q_net.head.training  # acting leaves the modes as they were


def test_dueling_combination():
    value = th.tensor([[[1.0]]])
    advantages = th.tensor([[[1.0], [2.0], [3.0]]])
    th.testing.assert_close(dueling_combine(value, advantages), th.tensor([[[0.0], [1.0], [2.0]]]))


class _FixedQ(nn.Module):
    def __init__(self, values):
        super().__init__()
        self.values = th.tensor([values])

    def forward(self, obs):
        return self.values.expand(obs.shape[0], -1)


@pytest.mark.parametrize("double_q, expected", [(True, 1.0), (False, 3.0)])
def test_double_q_target_uses_the_online_argmax(double_q, expected):
    model = small_dqn(double_q=double_q, distributional=False, noisy=False, prioritized_replay=False)
    model.q_net = _FixedQ([0.0, 5.0, 1.0])  # online: argmax 1
    model.q_net_target = _FixedQ([3.0, 1.0, 2.0])  # target: max 3, value at the online argmax 1
    shape = (2, *model.observation_space.shape)
    data = ReplayBufferSamples(
        observations=th.zeros(shape),
        actions=th.zeros(2, 1),
        next_observations=th.zeros(shape),
        dones=th.zeros(2, 1),
        rewards=th.zeros(2, 1),
        discounts=th.ones(2, 1),
    )
    th.testing.assert_close(model.td_target(data), th.full((2, 1), expected))
    # Huber(current Q(s, a) = 0, target) = |target| - 0.5 for |target| >= 1, per sample, and their mean
    target = model.td_target(data)
    th.testing.assert_close(model.td_losses(th.zeros(2, 1), target), th.full((2,), expected - 0.5))
    th.testing.assert_close(model.td_loss(th.zeros(2, 1), target), th.tensor(expected - 0.5))
    th.testing.assert_close(model.target_values(target), target)
    (q,) = model.q_values(th.full((2, 1), 4.0))
    th.testing.assert_close(q, th.full((2, 1), 4.0))


def test_distributional_critic_protocol():
    """C51: outputs are the atom logits at the stored actions, q_values their expectation over the
    support, target_values the projected target's mean, td_losses the cross-entropies."""
    model = small_dqn()
    shape = (3, *model.observation_space.shape)
    observations = th.randint(0, 256, shape, dtype=th.uint8)
    actions = th.tensor([[0], [2], [4]])
    model.policy.set_training_mode(False)
    with th.no_grad():
        outputs = model.outputs(model.encoder(observations), actions)
        logits = model.q_net.head(model.encoder(observations))
    support = model.policy.support
    assert outputs.shape == (3, support.numel())
    th.testing.assert_close(outputs, logits[th.arange(3), actions.view(-1)])
    (q,) = model.q_values(outputs)
    th.testing.assert_close(q, (outputs.softmax(-1) * support).sum(-1, keepdim=True))
    target = th.zeros(3, support.numel())
    target[:, 0] = 1.0  # all mass on the lowest atom
    th.testing.assert_close(model.target_values(target), th.full((3, 1), support[0].item()))
    th.testing.assert_close(model.td_losses(outputs, target), -outputs.log_softmax(-1)[:, 0])


def test_n_step_targets_from_the_buffer():
    model = small_dqn(gamma=0.9, prioritized_replay=False)
    model.learn(60)
    buffer = model.replay_buffer
    assert type(buffer) is FrameStackNStepReplayBuffer and buffer.n_steps == 3
    slot = 10  # mid-episode (50-step episodes)
    sample = buffer._get_samples(np.array([slot]), env_indices=np.array([0]))
    r = buffer.rewards[slot : slot + 3, 0]
    assert sample.rewards.item() == pytest.approx(r[0] + 0.9 * r[1] + 0.81 * r[2], rel=1e-5)
    assert sample.discounts.item() == pytest.approx(0.9**3)
    assert sample.dones.item() == 0.0


def test_prioritized_sampling_matches_priorities():
    np.random.seed(0)
    space = gym.spaces.Box(0, 255, (4, 8, 8), np.uint8)
    buffer = PrioritizedFrameStackNStepReplayBuffer(
        40, space, gym.spaces.Discrete(2), "cpu", frame_stack=4, alpha=0.5, beta=0.4
    )
    obs = np.zeros((1, 4, 8, 8), np.uint8)
    for t in range(40):
        next_obs = obs.copy()
        next_obs[0, :-1], next_obs[0, -1] = obs[0, 1:], t + 1
        buffer.add(obs, next_obs, np.array([0]), np.array([0.0]), np.array([False]), [{}])
        obs = next_obs
    assert np.all(buffer.priorities == 1.0)  # new transitions get the max priority (1)
    slots = np.arange(4, 40)  # the first 4 need the reset frame, kept; all are sampleable
    raw = np.random.uniform(0.1, 4.0, size=slots.size)
    buffer.update_priorities(slots, np.zeros_like(slots), raw)
    buffer.update_priorities(np.arange(4), np.zeros(4, dtype=int), np.zeros(4))
    expected_p = buffer.priorities[:, 0] / buffer.priorities.sum()
    np.testing.assert_allclose(buffer.priorities[slots, 0], (raw + 1e-6) ** 0.5)
    counts = np.zeros(40)
    n_draws = 40_000
    for _ in range(n_draws // 100):
        sample = buffer.sample(100)
        np.add.at(counts, sample.indices, 1)
    expected = expected_p * n_draws
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 80  # 39 degrees of freedom: p(chi2 > 80) < 1e-4
    # importance weights: (N P(i))^-beta over the batch maximum
    w = (40 * expected_p[sample.indices]) ** -0.4
    th.testing.assert_close(sample.weights.view(-1), th.as_tensor(w / w.max(), dtype=th.float32))


def test_short_real_atari_run_logs_s_nd_and_loss():
    env = gym.make("atari100k-pong")
    model = DQNALIX("CnnPolicy", env, buffer_size=300, learning_starts=100, batch_size=4, seed=0)
    model.set_logger(configure(None, []))
    assert isinstance(model.replay_buffer, PrioritizedFrameStackNStepReplayBuffer)
    assert sum(isinstance(m, ALIX) for m in model.encoder.modules()) == 1  # after the final ReLU only
    assert model.encoder.adaptive_shift.nd_target == 0.75  # preset "atari"
    assert model.policy.optimizer.param_groups[0]["eps"] == 1.5e-4
    model.learn(130)
    logged = model.logger.name_to_value
    assert {"alix/S", "alix/nd", "train/loss"} <= set(logged)
    assert logged["alix/S"] != 1.0 and model._n_updates == 2 * 30  # 2 updates per step after step 100
    th.testing.assert_close(model.q_net_target.state_dict(), model.q_net.state_dict())  # period 1


def test_der_has_no_regularizer_and_epsilon_greedy_variant():
    der = small_dqn(DER)
    assert der.encoder.adaptive_shift is None and not any(isinstance(m, ALIX) for m in der.encoder.modules())
    der.set_logger(configure(None, []))
    der.learn(60)
    assert "alix/S" not in der.logger.name_to_value and "alix/nd" in der.logger.name_to_value
    plain = small_dqn(noisy=False, distributional=False, dueling=False, exploration_fraction=0.5)
    assert not any(isinstance(m, NoisyLinear) for m in plain.policy.modules())
    plain.learn(100)
    assert plain.exploration_rate < 1.0 and plain.q_net.head(th.zeros(1, 50)).shape == (1, 5)
    with pytest.raises(
        ValueError, match=r"^regularizer = 'none' conflicts with policy_kwargs.encoder_kwargs"
    ):
        small_dqn(regularizer="none", policy_kwargs=dict(encoder_kwargs=dict(regularizer="alix")))


def test_save_load_round_trip(tmp_path):
    model = small_dqn()
    model.learn(80)
    path = tmp_path / "dqn_alix.zip"
    model.save(path)
    loaded = DQNALIX.load(path, env=dqn_env())
    assert loaded.encoder.adaptive_shift.S.item() == model.encoder.adaptive_shift.S.item() != 1.0
    assert loaded.q_net_target.encoder.adaptive_shift is loaded.encoder.adaptive_shift  # one S
    th.testing.assert_close(loaded.policy.state_dict(), model.policy.state_dict())
    opt_a, opt_b = model.policy.optimizer.state_dict(), loaded.policy.optimizer.state_dict()
    assert opt_a["param_groups"][0]["eps"] == opt_b["param_groups"][0]["eps"] == 1.5e-4
    for key, state in opt_a["state"].items():
        th.testing.assert_close(opt_b["state"][key]["exp_avg"], state["exp_avg"])
    obs = np.stack([dqn_env().reset(seed=s)[0] for s in range(4)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, True)[0])
    loaded.learn(20, reset_num_timesteps=False)  # training resumes


def test_paper_human_normalized_scores():
    assert human_normalized("atari100k-pong", 14.6) == pytest.approx(1.0)
    assert human_normalized("ms-pacman", 307.3) == pytest.approx(0.0)
    mean, median = hns_mean_median(PAPER_ALIX_SCORES)
    assert len(PAPER_ALIX_SCORES) == 26
    assert round(mean, 3) == PAPER_ALIX_HNS_MEAN and round(median, 3) == PAPER_ALIX_HNS_MEDIAN
    with pytest.raises(ValueError, match="valid:"):
        human_normalized("pacman", 1.0)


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
def test_learns_the_fixture_task(fast_path):
    """pixel-reach-discrete, fixed goal, 4 stacked grayscale frames: uniform random actions score
    10.5 +- 7.5 and the scripted policy 41.6 per 50-step episode; 3000 steps (2500 updates) get > 25,
    in float32, with the fast path and compiled."""
    model = small_dqn(
        gamma=0.9,  # returns up to 10: inside C51's [-10, 10] support
        learning_rate=3e-4,
        buffer_size=10_000,
        learning_starts=500,
        batch_size=32,
        gradient_steps=1,
        **fast_path,
    )
    model.learn(3000)
    eval_env = dqn_env()
    eval_env.reset(seed=100)  # fixed start positions: unseeded, 5 episodes of one model scored 24-31
    mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True, warn=False)
    assert mean_return > 25, mean_return


@pytest.mark.parametrize("interval", [1, 2000])
def test_target_network_mixes_with_the_online_s(interval):
    model = small_dqn(target_update_interval=interval)
    model.learn(60)  # 20 updates: S moved, and with 2000 the target was never copied
    online, target = model.encoder, model.q_net_target.encoder
    s = online.adaptive_shift.S
    assert s.item() != 1.0 and target.adaptive_shift is online.adaptive_shift
    radii = [m.radius() for m in target.modules() if isinstance(m, ALIX)]
    assert len(radii) == 1 and all(r is s for r in radii)
    if interval == 2000:  # the target's weights are still the initial ones
        assert not th.equal(target.convs[0].weight, online.convs[0].weight)
