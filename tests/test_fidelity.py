"""TD3ALIX against the released A-LIX code: initialisation, the batched critic, n-step sampling,
where ND is measured and the step of the first update (docs/td3_alix.md, "Equal to the released code").
"""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TD3_QUICK

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix import layers
from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug
from sb3_alix.td3_alix.policies import DrQCritic, EnsembleLinear


def singular_values(weight: th.Tensor) -> th.Tensor:
    return th.linalg.svdvals(weight.detach().double().flatten(1))


# ---------------------------------------------------------------- initialisation
def test_released_preset_initialisation():
    """Q heads (all three layers of both) orthogonal with gain sqrt(2); actor and trunks 1; convs
    sqrt(2); every bias 0 (trunk width 50, hidden 256)."""
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("pixel-reach"),
        buffer_size=100,
        batch_size=16,
        seed=0,
        policy_kwargs=dict(hidden_dim=256),
    )
    policy = model.policy
    assert policy.q_heads == "ensemble" and policy.q_head_init == "relu"
    heads = policy.critic.head_layers()
    assert len(heads) == 3 and all(isinstance(layer, EnsembleLinear) for layer in heads)
    for layer in heads:
        for member in layer.weight:  # (in, out) per Q head
            sv = singular_values(member)
            assert sv.mean().item() == pytest.approx(math.sqrt(2), rel=0.01)
            assert th.allclose(sv, th.full_like(sv, math.sqrt(2)), rtol=1e-4)  # orthogonal
    linears = [
        m for m in (*policy.actor.modules(), *policy.critic.trunk.modules()) if isinstance(m, th.nn.Linear)
    ]
    assert len(linears) == 5  # actor: trunk + 3 policy layers; critic: trunk
    for layer in linears:
        sv = singular_values(layer.weight)
        assert sv.mean().item() == pytest.approx(1.0, rel=0.01)
    convs = [m for m in policy.encoder.modules() if isinstance(m, th.nn.Conv2d)]
    assert len(convs) == 4
    for conv in convs:
        assert singular_values(conv.weight).mean().item() == pytest.approx(math.sqrt(2), rel=0.01)
    biases = [p for name, p in policy.named_parameters() if name.endswith("bias")]
    assert len(biases) == 4 + 5 + 5 + 5  # convs; actor, critic, target: trunk Linear + LayerNorm, 3 layers
    assert all(not b.any() for b in biases)
    target = policy.critic_target.state_dict()
    assert all(th.equal(v, target[k]) for k, v in policy.critic.state_dict().items())


@pytest.mark.parametrize(
    "policy_kwargs, layout, gain",
    [
        (dict(q_head_init="linear"), "ensemble", 1.0),  # the released layout with DrQ-v2's init
        (dict(encoder_kwargs=dict(preset="paper")), "separate", 1.0),  # other presets: as before
        (dict(q_heads="separate"), "separate", math.sqrt(2)),
    ],
)
def test_critic_switches(policy_kwargs, layout, gain):
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("pixel-reach"),
        buffer_size=100,
        batch_size=16,
        policy_kwargs=dict(hidden_dim=64, **policy_kwargs),
    )
    critic = model.policy.critic
    assert critic.q_heads == layout
    if layout == "separate":
        assert isinstance(critic.q1[0], th.nn.Linear) and critic.q1[0].in_features == 50 + 2
    for layer in critic.head_layers():
        for member in layer.weight if isinstance(layer, EnsembleLinear) else [layer.weight]:
            assert singular_values(member).mean().item() == pytest.approx(gain, rel=0.01)


def test_critic_switches_are_checked():
    with pytest.raises(
        ValueError, match=r"^policy_kwargs.q_heads = 'twin': must be one of 'ensemble', 'separate'$"
    ):
        TD3ALIX(
            "CnnPolicy",
            gym.make("pixel-reach"),
            buffer_size=100,
            batch_size=16,
            policy_kwargs=dict(q_heads="twin"),
        )
    with pytest.raises(
        ValueError, match=r"^policy_kwargs.q_head_init = 2.0: must be one of 'relu', 'linear'$"
    ):
        TD3ALIX(
            "CnnPolicy",
            gym.make("pixel-reach"),
            buffer_size=100,
            batch_size=16,
            policy_kwargs=dict(q_head_init=2.0),
        )
    with pytest.raises(ValueError, match=r"^replay_buffer_kwargs.tail_windows = 'no': must be a bool"):
        TD3ALIX(
            "CnnPolicy",
            gym.make("pixel-reach"),
            buffer_size=100,
            batch_size=16,
            replay_buffer_kwargs=dict(tail_windows="no"),
        )


# ---------------------------------------------------------------- the batched critic
def test_ensemble_critic_equals_two_separate_heads():
    """Same weights -> same Q values and gradients (inputs and every parameter), float64."""
    th.manual_seed(0)
    repr_dim, action_dim, features_dim, hidden = 40, 3, 10, 16
    separate = DrQCritic(repr_dim, action_dim, features_dim, hidden, "separate").double()
    ensemble = DrQCritic(repr_dim, action_dim, features_dim, hidden, "ensemble").double()
    separate.init_weights(math.sqrt(2))
    for layer in separate.head_layers():
        th.nn.init.normal_(layer.bias)  # non-zero biases, so that they are compared too
    ensemble.trunk.load_state_dict(separate.trunk.state_dict())
    with th.no_grad():
        for depth, layer in enumerate(ensemble.head_layers()):
            for member, head in enumerate((separate.q1, separate.q2)):
                layer.weight[member] = head[2 * depth].weight.T
                layer.bias[member, 0] = head[2 * depth].bias

    features = th.randn(7, repr_dim, dtype=th.float64)
    actions = th.rand(7, action_dim, dtype=th.float64) * 2 - 1
    weights = th.randn(7, 1, dtype=th.float64)
    results = []
    for critic in (separate, ensemble):
        f, a = features.clone().requires_grad_(), actions.clone().requires_grad_()
        q1, q2 = critic(f, a)
        assert q1.shape == q2.shape == (7, 1)
        ((q1 * weights).sum() + q2.pow(2).sum()).backward()
        head_grads = [
            [layer.weight.grad.T, layer.bias.grad]
            if isinstance(layer, th.nn.Linear)
            else [layer.weight.grad[m] for m in range(2)] + [layer.bias.grad[m, 0] for m in range(2)]
            for layer in critic.head_layers()
        ]
        results.append((q1, q2, f.grad, a.grad, [p.grad for p in critic.trunk.parameters()], head_grads))
    (s1, s2, sf, sa, st, sh), (e1, e2, ef, ea, et, eh) = results
    for x, y in [(s1, e1), (s2, e2), (sf, ef), (sa, ea), *zip(st, et, strict=True)]:
        assert th.allclose(x, y, rtol=0, atol=1e-10)
    # separate: [q1.0, q1.2, q1.4, q2.0, q2.2, q2.4]; ensemble: per depth [W1, W2, b1, b2]
    for depth in range(3):
        w1, b1 = sh[depth]
        w2, b2 = sh[3 + depth]
        for x, y in zip([w1, w2, b1, b2], eh[depth], strict=True):
            assert th.allclose(x, y, rtol=0, atol=1e-10)


# ---------------------------------------------------------------- n-step windows at episode ends
def three_episode_buffer(buffer_class=FrameStackNStepReplayBuffer, **kwargs):
    """Episodes A (slots 0-3, truncated), B (4-5, terminated), C (6-8, still running); reward of slot
    i is i + 1 and its action is i, so that every sample names its slot."""
    space = gym.spaces.Box(0, 255, (1, 2, 2), np.uint8)
    buffer = buffer_class(
        16, space, gym.spaces.Box(-100, 100, (1,)), "cpu", n_steps=3, gamma=0.5, frame_stack=1,
        min_episode_length=1, **kwargs,
    )  # fmt: skip
    frame = 0
    for length, end in [(4, "truncated"), (2, "terminated"), (3, None)]:
        frame += 1
        obs = np.full((1, 1, 2, 2), frame, np.uint8)
        for step in range(length):
            frame += 1
            next_obs = np.full((1, 1, 2, 2), frame, np.uint8)
            last = step == length - 1
            slot = buffer.pos
            buffer.add(
                obs, next_obs, np.array([[slot]], np.float32), np.array([slot + 1.0]),
                np.array([last and end is not None]), [{"TimeLimit.truncated": last and end == "truncated"}],
            )  # fmt: skip
            obs = next_obs
    return buffer


# slot: (return, discount, done) with n = 3, gamma = 1/2, by hand
WINDOWS = {
    0: (1 + 2 / 2 + 3 / 4, 1 / 8, 0),
    1: (2 + 3 / 2 + 4 / 4, 1 / 8, 0),  # ends at A's truncation: bootstraps
    2: (3 + 4 / 2, 1 / 4, 0),
    3: (4, 1 / 2, 0),
    4: (5 + 6 / 2, 1 / 4, 1),  # B terminates
    5: (6, 1 / 2, 1),
    6: (7 + 8 / 2 + 9 / 4, 1 / 8, 0),
    7: (8 + 9 / 2, 1 / 4, 0),  # the newest slot cuts the window
    8: (9, 1 / 2, 0),
}


@pytest.mark.parametrize("tail_windows, expected", [(True, set(range(9))), (False, {0, 1, 6})])
@pytest.mark.parametrize(
    "buffer_class", [FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer]
)
def test_n_step_tail_option(tail_windows, expected, buffer_class):
    buffer = three_episode_buffer(buffer_class, tail_windows=tail_windows)
    slots = np.arange(9)
    assert set(slots[buffer.sampleable(slots, np.zeros(9, int))]) == expected
    samples = buffer._get_samples(np.array(sorted(expected)), env_indices=np.zeros(len(expected), int))
    for slot, ret, disc, done in zip(
        samples.actions[:, 0].int().tolist(), samples.rewards[:, 0].tolist(), samples.discounts[:, 0].tolist(),
        samples.dones[:, 0].tolist(), strict=True,
    ):  # fmt: skip
        assert (ret, disc, done) == WINDOWS[slot]
    np.random.seed(0)
    drawn = {int(a) for _ in range(20) for a in buffer.sample(64).actions[:, 0]}
    assert drawn == expected  # sample() draws exactly these (and all of them)
    if not tail_windows:
        with pytest.raises(ValueError, match="not sampleable"):
            buffer._get_samples(np.array([2]), env_indices=np.array([0]))


@pytest.mark.parametrize(
    "kwargs, tail_windows",
    [
        ({}, False),  # released preset: the released code's sampling
        (dict(policy_kwargs=dict(hidden_dim=32, encoder_kwargs=dict(preset="paper"))), True),
        (dict(replay_buffer_kwargs=dict(tail_windows=True)), True),  # the user's choice wins
    ],
)
def test_td3alix_tail_windows_default(kwargs, tail_windows):
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("pixel-reach"),
        buffer_size=100,
        batch_size=16,
        **{"policy_kwargs": dict(hidden_dim=32), **kwargs},
    )
    assert model.replay_buffer.tail_windows is tail_windows


# ---------------------------------------------------------------- ND and the first update
class UpdateSpy:
    """Records, for each ``train()`` call of ``model`` (one update each), the agent step, the stored
    transitions and the number of ND computations (``nd_score`` calls) in it."""

    def __init__(self, model, monkeypatch):
        self.updates: list[tuple[int, int, int]] = []
        calls = []
        real_score, real_train = layers.nd_score, model.train
        monkeypatch.setattr(layers, "nd_score", lambda *a, **k: calls.append(1) or real_score(*a, **k))

        def train(*args, **kwargs):
            before = len(calls)
            real_train(*args, **kwargs)
            self.updates.append((model.num_timesteps, model.replay_buffer.size(), len(calls) - before))

        model.train = train


def test_noaug_measures_nd_only_on_logged_updates(monkeypatch):
    model = TD3NoAug("CnnPolicy", gym.make("pixel-reach"), seed=0, nd_log_every=3, **TD3_QUICK)
    spy = UpdateSpy(model, monkeypatch)
    model.learn(34)
    assert [nd for _, _, nd in spy.updates] == [1, 0, 0, 1, 0, 0, 1]
    assert model.encoder.nd_probe.backward_passes == model._n_updates == 7


def test_alix_measures_nd_on_every_update(monkeypatch):
    model = TD3ALIX("CnnPolicy", gym.make("pixel-reach"), seed=0, nd_log_every=3, **TD3_QUICK)
    spy = UpdateSpy(model, monkeypatch)
    model.learn(30)
    assert [nd for _, _, nd in spy.updates] == [1] * 5
    assert model.encoder.adaptive_shift.adam_steps.item() == 5  # S stepped by each


def test_nd_log_every_is_checked():
    with pytest.raises(ValueError, match=r"^nd_log_every = 0: must be an int >= 1"):
        TD3NoAug("CnnPolicy", gym.make("pixel-reach"), buffer_size=100, nd_log_every=0)
    with pytest.raises(ValueError, match=r"^log_every = 1.5: must be an int >= 1$"):
        layers.NDProbe(log_every=1.5)


def test_first_update_follows_agent_step_2002(monkeypatch):
    """SB3's loop: with the defaults (learning_starts 2000, train_freq 2) the first update sees
    2002 stored transitions; the released code's first sees 2000 (docs/td3_alix.md)."""
    model = TD3NoAug(
        "CnnPolicy",
        gym.make("pixel-reach"),
        seed=0,
        buffer_size=2100,
        batch_size=4,
        policy_kwargs=dict(hidden_dim=32),
    )
    spy = UpdateSpy(model, monkeypatch)
    model.learn(2004)
    assert [(step, stored) for step, stored, _ in spy.updates] == [(2002, 2002), (2004, 2004)]
