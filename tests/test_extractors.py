"""ALIXCnn on its own and dropped into stock SB3 / sb3-contrib algorithms."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import QRDQN, TQC
from stable_baselines3 import DDPG, DQN, SAC, TD3
from stable_baselines3.common.envs import FakeImageEnv

from sb3_alix import ALIXCnn
from sb3_alix.checks import BadArgument
from sb3_alix.layers import ALIX, LIX, AdaptiveRandomShift, RandomShift

IMAGE = gym.spaces.Box(0, 255, (9, 84, 84), np.uint8)


def test_drqv2_encoder_shapes_and_layers():
    enc = ALIXCnn(IMAGE)
    assert enc.conv_output_shape == (32, 35, 35)
    assert enc(th.rand(4, 9, 84, 84)).shape == (4, 50)
    assert sum(isinstance(m, ALIX) for m in enc.modules()) == 4  # after every ReLU
    flat = ALIXCnn(IMAGE, projection=False)
    assert flat.features_dim == 32 * 35 * 35 == 39200


def test_atari_encoder_shapes_and_preset():
    enc = ALIXCnn(gym.spaces.Box(0, 255, (4, 84, 84), np.uint8), arch="atari")
    assert enc.conv_output_shape == (32, 37, 37)
    assert sum(isinstance(m, ALIX) for m in enc.modules()) == 1  # final ReLU only
    assert enc.adaptive_shift.nd_target == 0.75 and enc.adaptive_shift.lr == 1e-4


@pytest.mark.parametrize(
    "regularizer,layer", [("lix", LIX), ("shift", RandomShift), ("adaptive_shift", AdaptiveRandomShift)]
)
def test_regularizer_choices(regularizer, layer):
    enc = ALIXCnn(IMAGE, regularizer=regularizer)
    assert any(type(m) is layer for m in enc.modules())
    assert enc(th.rand(2, 9, 84, 84)).shape == (2, 50)
    assert (enc.adaptive_shift is not None) == (regularizer == "adaptive_shift")
    plain = ALIXCnn(IMAGE, regularizer="none")
    assert not any(isinstance(m, (LIX, RandomShift, AdaptiveRandomShift)) for m in plain.modules())


def test_orthogonal_init_and_zero_bias():
    enc = ALIXCnn(IMAGE)
    conv = enc.convs[3]
    w = conv.weight.view(32, -1)
    gain = th.nn.init.calculate_gain("relu")
    assert th.allclose(w @ w.T, gain**2 * th.eye(32), atol=1e-4)
    assert th.count_nonzero(conv.bias) == 0


def test_s_adapts_in_train_mode_only():
    enc = ALIXCnn(IMAGE)
    s0 = enc.adaptive_shift.S.item()
    x = th.rand(8, 9, 84, 84)
    enc.eval()
    out = enc(x)
    assert th.equal(out, enc(x))  # deterministic: no mixing in eval
    out.sum().backward()
    assert enc.adaptive_shift.S.item() == s0
    enc.train()
    enc(x).pow(2).sum().backward()
    assert enc.adaptive_shift.S.item() != s0
    assert enc.nd_probe.last_nd is not None


@pytest.mark.parametrize(
    "space,match",
    [
        (gym.spaces.Box(-1, 1, (10,), np.float32), "channel-first image"),
        (gym.spaces.Box(0, 255, (84, 84, 9), np.uint8), "channel-last"),
        (gym.spaces.Box(0, 1, (9, 84, 84), np.float32), "normalized_image"),
        (gym.spaces.Discrete(3), "channel-first image"),
        (gym.spaces.Box(0, 255, (3, 12, 12), np.uint8), "too small"),
        (gym.spaces.Box(0, 255, (3, 2, 2), np.uint8), "2x2 is too small"),  # channel-first, not channel-last
    ],
)
def test_bad_observation_space_is_rejected(space, match):
    with pytest.raises(ValueError, match=match):
        ALIXCnn(space)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_float_images_are_caught_where_they_enter(bad):
    encoder = ALIXCnn(gym.spaces.Box(0, 1, (9, 84, 84), np.float32), normalized_image=True)
    observations = th.rand(4, 9, 84, 84)
    observations[2, 0, 5, 5] = bad
    with pytest.raises(ValueError, match=r"non-finite values .* batch rows \[2\]"):
        encoder(observations)


def test_pixels_are_scaled_in_one_place():
    """uint8 pixels (as stored) and SB3's divided floats (what SB3 policies pass) reach the convs as
    the same ``x / 255 - 0.5``, so both give the same feature maps bitwise."""
    encoder = ALIXCnn(gym.spaces.Box(0, 255, (9, 24, 24), np.uint8)).eval()
    pixels = th.randint(0, 256, (2, 9, 24, 24), dtype=th.uint8)
    by_hand = th.as_tensor(pixels.numpy().astype(np.float32) / np.float32(255) - np.float32(0.5))
    assert th.equal(encoder.preprocess(pixels), by_hand)
    assert th.equal(encoder.preprocess(pixels.float() / 255.0), by_hand)
    assert th.equal(encoder.feature_maps(pixels), encoder.convs(by_hand))
    assert th.equal(encoder(pixels), encoder(pixels.float() / 255.0))


def test_a_shared_s_is_the_same_module():
    online = ALIXCnn(IMAGE)
    copy = ALIXCnn(IMAGE, adaptive_shift=online.adaptive_shift)
    assert copy.adaptive_shift is online.adaptive_shift
    assert all(m.shift is online.adaptive_shift for m in copy.modules() if isinstance(m, ALIX))
    with pytest.raises(BadArgument) as refused:
        ALIXCnn(IMAGE, regularizer="lix", adaptive_shift=online.adaptive_shift)
    assert (
        refused.value.name == "adaptive_shift"
        and "regularizer 'alix' or 'adaptive_shift'" in refused.value.allowed
    )
    with pytest.raises(BadArgument) as refused:
        ALIXCnn(IMAGE, adaptive_shift=1.0)
    assert (refused.value.name, refused.value.value) == ("adaptive_shift", 1.0)


@pytest.mark.parametrize(
    "kwargs,name,allowed",
    [
        ({"regularizer": "cutout"}, "regularizer", "'alix', 'lix', 'shift'"),
        ({"preset": "mine"}, "preset", "'released', 'paper', 'atari'"),
        ({"alix_layers": "first"}, "alix_layers", "'all', 'last' or None"),
        ({"arch": "nature"}, "arch", "'drqv2', 'atari'"),
        ({"features_dim": 0}, "features_dim", ">= 1"),
        ({"lix_shift": -1.0}, "lix_shift", ">= 0"),
        ({"shift_pad": 2.5}, "shift_pad", "an int >= 0"),
        ({"per_sample": 1}, "per_sample", "a bool"),
        (
            {"alix_kwargs": {"target": 0.5}},
            "alix_kwargs.target",
            "a parameter of AdaptiveShift (did you mean",
        ),
        ({"alix_kwargs": {"nd_target": -0.1}}, "alix_kwargs.nd_target", ">= 0"),
        ({"alix_kwargs": {"min_shift": 3.0}}, "alix_kwargs.min_shift", "[0, max_shift = 2.5]"),
    ],
)
def test_bad_options_are_rejected(kwargs, name, allowed):
    with pytest.raises(BadArgument) as refused:
        ALIXCnn(IMAGE, **kwargs)
    assert refused.value.name == name and allowed in refused.value.allowed, refused.value
    assert refused.value.value == next(iter(kwargs.values())) or "." in name


def test_dual_step_outside_backward():
    """With ``dual_step_in_backward=False`` (our agents) a backward only measures ND; ``dual_step``
    steps S on it once; inside ``dual_steps_paused`` neither moves S."""
    enc = ALIXCnn(IMAGE, dual_step_in_backward=False)
    shift = enc.adaptive_shift
    s0 = shift.S.clone()
    x = th.rand(4, 9, 84, 84)
    enc(x).pow(2).sum().backward()
    assert th.equal(shift.S, s0) and shift.adam_steps.item() == 0
    nd = enc.nd_probe.last_nd.clone()
    enc.dual_step()
    reference = ALIXCnn(IMAGE).adaptive_shift
    reference.dual_step(nd)
    assert th.equal(shift.S, reference.S) and shift.adam_steps.item() == 1
    enc.dual_step()  # nothing measured since the last step
    assert shift.adam_steps.item() == 1
    with enc.dual_steps_paused():
        enc(x).pow(2).sum().backward()
        enc.dual_step()
    assert th.equal(shift.S, reference.S) and shift.adam_steps.item() == 1
    assert not enc.nd_probe.steps_paused
    dropped_in = ALIXCnn(IMAGE)  # the default: the probe steps S inside the backward, unless paused
    with dropped_in.dual_steps_paused():
        dropped_in(x).pow(2).sum().backward()
    assert dropped_in.adaptive_shift.adam_steps.item() == 0 and dropped_in.nd_probe.last_nd is not None


# ---------------------------------------------------------------- drop-in with SB3
def image_env(discrete: bool) -> FakeImageEnv:
    return FakeImageEnv(action_dim=2, screen_height=36, screen_width=36, n_channels=3, discrete=discrete)


def extractors_of(model) -> list[ALIXCnn]:
    return [m for m in model.policy.modules() if isinstance(m, ALIXCnn)]


DROP_IN = [
    (SAC, False, {}),
    (TD3, False, {}),
    (DDPG, False, {}),
    (TQC, False, {"top_quantiles_to_drop_per_net": 1}),
    (DQN, True, {"target_update_interval": 50}),
    (QRDQN, True, {"target_update_interval": 50}),
]


@pytest.mark.parametrize("algo,discrete,kwargs", DROP_IN, ids=[a.__name__ for a, _, _ in DROP_IN])
def test_drop_in_trains_adapts_s_and_round_trips(algo, discrete, kwargs, tmp_path):
    model = algo(
        "CnnPolicy",
        image_env(discrete),
        buffer_size=500,
        learning_starts=50,
        batch_size=16,
        policy_kwargs=dict(features_extractor_class=ALIXCnn, features_extractor_kwargs=dict(features_dim=32)),
        seed=0,
        **kwargs,
    )
    initial = [e.adaptive_shift.S.item() for e in extractors_of(model)]
    model.learn(200)
    trained = extractors_of(model)
    # the extractors trained by a loss (not the frozen target copies) moved their S
    moved = [e for e, s0 in zip(trained, initial, strict=True) if e.adaptive_shift.S.item() != s0]
    assert moved, "S never changed during learn()"
    assert all(np.isfinite(e.adaptive_shift.S.item()) for e in trained)

    obs = model.observation_space.sample()[None]
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=image_env(discrete))
    loaded_action, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(loaded_action, action, rtol=1e-5)
    for a, b in zip(trained, extractors_of(loaded), strict=True):
        assert th.equal(a.adaptive_shift.S, b.adaptive_shift.S)
        assert th.equal(a.adaptive_shift.adam_v, b.adaptive_shift.adam_v)
    loaded.learn(20)  # continues training after loading
