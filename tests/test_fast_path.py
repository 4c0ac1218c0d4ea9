"""The opt-in fast paths (bf16 autocast, channels-last): the LIX mix, ND, the encoder, the agents."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix import DQNALIX, TD3ALIX, ALIXCnn
from sb3_alix.fast_path import retain_freed_memory
from sb3_alix.layers import lix_shift, nd_score

CHANNELS_LAST = th.channels_last
# bfloat16 keeps 8 significant bits: one rounding of a value is within 2^-8 of it relatively
BF16_RTOL = 2**-7


def _map(seed=0, shape=(6, 4, 11, 13)):
    return th.randn(*shape, generator=th.Generator().manual_seed(seed))


SHIFTS = {
    "shared": th.tensor([0.7, -1.3]),
    "per sample": th.tensor([[0.7, -1.3], [-2.2, 0.4], [1.9, 1.1], [0.0, -0.5], [2.4, -2.4], [-0.1, 0.9]]),
    "larger than the map": th.tensor([12.5, -3.0]),
}


@pytest.mark.parametrize("kind", list(SHIFTS))
def test_channels_last_mix_equals_contiguous_exactly(kind):
    """The same lerps in another memory layout: forward and backward bitwise equal."""
    z, grad, shift = _map(0), _map(1), SHIFTS[kind]
    z_cl = z.contiguous(memory_format=CHANNELS_LAST).requires_grad_()
    z = z.clone().requires_grad_()
    out, out_cl = lix_shift(z, shift), lix_shift(z_cl, shift)
    out.backward(grad)
    out_cl.backward(grad.contiguous(memory_format=CHANNELS_LAST))
    assert th.equal(out, out_cl) and th.equal(z.grad, z_cl.grad)
    if kind != "larger than the map":
        assert out_cl.is_contiguous(memory_format=CHANNELS_LAST)


@pytest.mark.parametrize("kind", list(SHIFTS))
def test_bf16_mix_matches_float32_within_bf16_rounding(kind):
    """A bf16 map mixed in bf16: each output is a convex combination of at most 4 inputs, so it is
    the float32 mix of the same (bf16) values up to a few bf16 roundings of the output's scale."""
    z, grad, shift = _map(0).bfloat16(), _map(1).bfloat16(), SHIFTS[kind]
    z16 = z.clone().requires_grad_()
    z32 = z.float().requires_grad_()
    out16, out32 = lix_shift(z16, shift), lix_shift(z32, shift)
    out16.backward(grad)
    out32.backward(grad.float())
    assert out16.dtype == th.bfloat16 and z16.grad.dtype == th.bfloat16
    scale = z.abs().max().float()
    assert (out16.float() - out32).abs().max() <= 3 * BF16_RTOL * scale
    grad_scale = z32.grad.abs().max()
    assert (z16.grad.float() - z32.grad).abs().max() <= 4 * BF16_RTOL * grad_scale
    if kind != "larger than the map":  # (there every output is a border value: exact)
        assert (out16.float() - out32).abs().max() > 0  # it really ran in bf16


@pytest.mark.parametrize("kind", ["shared", "per sample"])
def test_channels_last_mix_gradcheck_float64(kind):
    z = _map(0, (6, 2, 7, 8)).double().contiguous(memory_format=CHANNELS_LAST).requires_grad_()
    assert th.autograd.gradcheck(lambda x: lix_shift(x, SHIFTS[kind].double()), (z,))


def test_nd_of_a_bf16_gradient_is_averaged_in_float32():
    grad = (_map(2, (256, 8, 9, 9)) * 1e-3).bfloat16()
    reference = nd_score(grad.float(), float64_mean=False)
    assert th.allclose(nd_score(grad, float64_mean=False), reference, rtol=1e-6)
    assert nd_score(grad, float64_mean=False).dtype == th.float32


SPACE = gym.spaces.Box(0, 255, (9, 36, 36), np.uint8)


@pytest.mark.parametrize("regularizer", ["alix", "none"])
def test_encoder_fast_paths_match_float32(regularizer):
    obs = th.randint(0, 256, (8, *SPACE.shape), dtype=th.uint8, generator=th.Generator().manual_seed(0))
    th.manual_seed(0)
    plain = ALIXCnn(SPACE, regularizer=regularizer, projection=False).eval()
    fast = {}
    for precision, channels_last in [("float32", True), ("bf16", False), ("bf16", True)]:
        th.manual_seed(0)
        fast[precision, channels_last] = ALIXCnn(
            SPACE, regularizer=regularizer, projection=False, precision=precision, channels_last=channels_last
        ).eval()
    reference = plain(obs)
    for (precision, channels_last), encoder in fast.items():
        assert th.equal(encoder.convs[0].weight, plain.convs[0].weight)  # same init draws
        assert encoder.convs[0].weight.is_contiguous(memory_format=CHANNELS_LAST) == channels_last
        features = encoder(obs)
        assert features.dtype == th.float32 and features.is_contiguous()
        tolerance = 1e-5 if precision == "float32" else 8 * BF16_RTOL
        error = (features - reference).abs().max() / reference.abs().max()
        assert error <= tolerance, (precision, channels_last, error.item())


def test_fast_path_arguments_are_checked_and_merged():
    env = gym.make("pixel-reach")
    with pytest.raises(ValueError, match=r"^precision = 'fp16': must be one of 'float32', 'bf16'$"):
        TD3ALIX("CnnPolicy", env, precision="fp16")
    with pytest.raises(ValueError, match=r"^channels_last = 1: must be a bool \(True/False\)$"):
        TD3ALIX("CnnPolicy", env, channels_last=1)
    conflict = dict(encoder_kwargs=dict(precision="float32", channels_last=False))
    with pytest.raises(
        ValueError,
        match=r"^precision = 'bf16' conflicts with policy_kwargs.encoder_kwargs.precision = 'float32'$",
    ):
        TD3ALIX("CnnPolicy", env, precision="bf16", policy_kwargs=conflict)
    model = TD3ALIX("CnnPolicy", env, precision="bf16", channels_last=True, buffer_size=100, batch_size=16)
    assert model.encoder.precision == "bf16" and model.encoder.channels_last
    default = TD3ALIX("CnnPolicy", env, buffer_size=100, batch_size=16)
    assert "precision" not in default.policy_kwargs["encoder_kwargs"]  # float32 kwargs as before


def test_bf16_save_load_round_trip(tmp_path):
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("pixel-reach"),
        seed=0,
        precision="bf16",
        channels_last=True,
        buffer_size=500,
        learning_starts=32,
        batch_size=8,
        policy_kwargs=dict(hidden_dim=32),
    )
    model.learn(60)
    model.save(tmp_path / "model")
    loaded = TD3ALIX.load(tmp_path / "model")
    assert loaded.encoder.precision == "bf16" and loaded.encoder.channels_last
    for (name, a), b in zip(
        model.policy.state_dict().items(), loaded.policy.state_dict().values(), strict=True
    ):
        assert th.equal(a, b), name
    obs = gym.make("pixel-reach").reset(seed=1)[0]
    assert np.array_equal(
        model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )


class _RecordS(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.trajectory: list[float] = []
        self.seen_updates = 0

    def _on_step(self) -> bool:
        if self.model._n_updates > self.seen_updates:  # once per update (S moves in each)
            self.seen_updates = self.model._n_updates
            self.trajectory.append(self.model.encoder.adaptive_shift.S.item())
        return True


def test_bf16_s_trajectory_stays_within_5_percent_of_float32():
    """The same seeded run (500 A-LIX updates) in float32 and with the fast path: S at every update
    within 5% of the float32 run's. ND on this small fixture lies near 1, so the target is 0.95 (with
    the released 0.535 S climbs to its bound at once): S rises for ~290 updates, then holds at 2.5 px.
    Measured: at most 1.0% apart."""
    trajectories = {}
    for precision in ("float32", "bf16"):
        model = TD3ALIX(
            "CnnPolicy",
            gym.make("pixel-reach"),
            seed=0,
            precision=precision,
            channels_last=precision == "bf16",
            buffer_size=2000,
            learning_starts=64,
            batch_size=16,
            policy_kwargs=dict(hidden_dim=64, encoder_kwargs=dict(alix_kwargs=dict(nd_target=0.95))),
        )
        record = _RecordS()
        model.learn(64 + 2 * 500 + 1, callback=record)
        trajectories[precision] = np.array(record.trajectory)
    f32, bf16 = trajectories["float32"], trajectories["bf16"]
    assert len(f32) == len(bf16) >= 500
    relative = np.abs(bf16 - f32) / f32
    assert relative.max() <= 0.05, (
        f"max relative S gap {relative.max():.3f} at update {relative.argmax() + 1}"
    )
    assert f32.argmax() > 100 and f32.max() - f32[0] > 1.0  # S really moved, for hundreds of updates


def test_dqn_alix_bf16_channels_last_update_runs():
    env = gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4)
    model = DQNALIX(
        "CnnPolicy", env, seed=0, precision="bf16", channels_last=True, learning_starts=16, batch_size=8
    )
    model.learn(40)
    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/loss"]) and logged["alix/S"] != 1.0
    assert model.q_net.encoder.convs[0].weight.dtype == th.float32  # master weights stay float32


def test_retain_freed_memory_takes_on_glibc():
    import platform

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert retain_freed_memory() is True  # both mallopt calls accepted
