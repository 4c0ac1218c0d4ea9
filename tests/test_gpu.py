"""CUDA against the CPU: one update of TD3NoAug and DQNALIX, the LIX mix, ND and the dual step of S,
replay batches through pinned memory, one update of the bf16 fast path, and the host synchronisations
of a compiled update. All marked ``gpu``: skipped without CUDA (tests/conftest.py)."""

import contextlib
import copy
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import ACTIONS, FakeVecNormalize, StackedEnvs, dqn_env, image_space

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix import PRESETS
from sb3_alix.buffers import (
    FrameStackNStepReplayBuffer,
    PinnedStaging,
    PrioritizedFrameStackNStepReplayBuffer,
)
from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.layers import AdaptiveShift, NDProbe, lix_shift, nd_score
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

pytestmark = pytest.mark.gpu

CUDA = th.device("cuda")
FILL, BATCH = 80, 32  # env steps of random actions before the update (learning_starts=100), batch size
FAST = dict(precision="bf16", channels_last=True)


@pytest.fixture(autouse=True)
def full_float32():
    """TF32 (cuDNN's default for convolutions) keeps 10 mantissa bits: off, so that CUDA and the CPU
    agree to float32 rounding."""
    saved = th.backends.cuda.matmul.allow_tf32, th.backends.cudnn.allow_tf32
    th.backends.cuda.matmul.allow_tf32 = th.backends.cudnn.allow_tf32 = False
    yield
    th.backends.cuda.matmul.allow_tf32, th.backends.cudnn.allow_tf32 = saved


def small_td3(device, cls=TD3NoAug, **kwargs):
    """A TD3ALIX-family agent on pixel-reach with a small replay, updating from step 100."""
    return cls(
        "CnnPolicy",
        gym.make("pixel-reach"),
        seed=0,
        device=device,
        buffer_size=500,
        learning_starts=100,
        batch_size=BATCH,
        **kwargs,
    )


def td3_no_aug(device, **kwargs):
    # exploration std 0: the target action's noise (drawn from each device's own stream) is zero
    return small_td3(device, std_schedule=0.0, **kwargs)


def small_dqn(device, **kwargs):
    """A DQNALIX on pixel-reach-discrete with a small replay, updating from step 100."""
    return DQNALIX(
        "CnnPolicy",
        dqn_env(),
        seed=0,
        device=device,
        buffer_size=500,
        learning_starts=100,
        batch_size=BATCH,
        **kwargs,
    )


def dqn_no_aug(device, **kwargs):
    # no noisy layers and no regulariser: the update draws nothing from torch's random streams
    return small_dqn(device, noisy=False, regularizer="none", **kwargs)


def twins(make):
    """A CPU model and a CUDA one with the same weights and replay contents, before their first update."""
    cpu, gpu = make("cpu"), make(CUDA)
    for model in (cpu, gpu):
        model.learn(FILL)  # uniform random actions only: both fill the same replay
    gpu.policy.load_state_dict(cpu.policy.state_dict())
    for name in ("frames", "actions", "rewards", "dones", "timeouts"):
        assert np.array_equal(getattr(gpu.replay_buffer, name), getattr(cpu.replay_buffer, name)), name
    return cpu, gpu


def one_update(model):
    """Parameters and buffers after one ``train`` step of ``model`` (replay draws seeded), and its logs."""
    np.random.seed(7)
    model.train(gradient_steps=1, batch_size=BATCH)
    return {k: v.detach().cpu() for k, v in model.policy.state_dict().items()}, dict(
        model.logger.name_to_value
    )


def assert_same_update(cpu, gpu, losses):
    before = {k: v.detach().clone() for k, v in cpu.policy.state_dict().items()}
    (want, want_logs), (got, got_logs) = one_update(cpu), one_update(gpu)
    assert max((want[k].float() - before[k].float()).abs().max().item() for k in want) > 1e-3  # it moved
    for key in want:
        th.testing.assert_close(got[key], want[key], rtol=1e-4, atol=1e-5, msg=key)
    for key in losses:
        assert got_logs[key] == pytest.approx(want_logs[key], rel=1e-4, abs=1e-6), key


def test_td3_update_on_cuda_equals_cpu():
    # Adam's first step is lr * g / (|g| + eps): a large eps keeps it smooth in g, so that gradients that
    # are zero up to rounding cannot flip a whole step between the devices
    cpu, gpu = twins(
        lambda device: td3_no_aug(
            device, learning_rate=1e-2, policy_kwargs=dict(hidden_dim=32, optimizer_kwargs=dict(eps=1e-2))
        )
    )
    assert_same_update(cpu, gpu, ["train/critic_loss", "train/actor_loss", "train/q_mean"])


def test_dqn_update_on_cuda_equals_cpu():
    """C51, dueling, double Q and prioritised replay (the importance weights, the new priorities)."""
    cpu, gpu = twins(
        lambda device: dqn_no_aug(
            device, learning_rate=1e-2, adam_eps=1e-2, policy_kwargs=dict(hidden_dim=32)
        )
    )
    assert_same_update(cpu, gpu, ["train/loss"])
    np.testing.assert_allclose(gpu.replay_buffer.priorities, cpu.replay_buffer.priorities, rtol=1e-4)


@pytest.mark.parametrize("shift", ["shared", "per_sample", "beyond_the_map"])
def test_lix_shift_on_cuda_equals_cpu(shift):
    gen = th.Generator().manual_seed(0)
    z = th.randn(8, 16, 11, 11, generator=gen)
    weights = th.randn(z.shape, generator=gen)
    shifts = {
        "shared": th.tensor([0.7, -1.3]),
        "per_sample": th.rand(8, 2, generator=gen) * 5 - 2.5,
        "beyond_the_map": th.tensor([10.4, -3.2]),  # the interpolation-matrix form
    }[shift]

    def mix_and_grad(device):
        z_d = z.to(device).requires_grad_()
        out = lix_shift(z_d, shifts.to(device))
        (out * weights.to(device)).sum().backward()
        assert out.device.type == th.device(device).type
        return out.detach().cpu(), z_d.grad.cpu()

    for got, want in zip(mix_and_grad(CUDA), mix_and_grad("cpu"), strict=True):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def gradient_maps(n=5):
    """Maps from smooth to rough (their ND spans the dual update's target)."""
    gen = th.Generator().manual_seed(1)
    ramp = th.linspace(0, 1, 9)
    smooth = (ramp[:, None] + ramp[None, :]).expand(16, 8, 9, 9)
    return [smooth + scale * th.randn(16, 8, 9, 9, generator=gen) for scale in np.geomspace(0.01, 10.0, n)]


@pytest.mark.parametrize(("form", "float64_mean"), [("released", True), ("released", False), ("paper", True)])
def test_nd_score_on_cuda_equals_cpu(form, float64_mean):
    for grad in gradient_maps():
        got = nd_score(grad.to(CUDA), form, float64_mean=float64_mean)
        assert got.device.type == CUDA.type
        th.testing.assert_close(
            got.cpu(), nd_score(grad, form, float64_mean=float64_mean), rtol=1e-5, atol=1e-7
        )


def released_shift() -> AdaptiveShift:
    return AdaptiveShift(**PRESETS["released"].shift.as_kwargs())


def test_dual_step_through_the_probe_on_cuda_equals_cpu():
    def steps(device):
        shift = released_shift().to(device)
        probe = NDProbe(shift).train()
        for grad in gradient_maps():
            z = th.zeros(grad.shape, device=device, requires_grad=True)
            probe(z).backward(grad.to(device))
        assert shift.S.device.type == th.device(device).type
        return [t.detach().cpu() for t in (shift.S, shift.adam_m, shift.adam_v, shift.adam_steps)]

    want = steps("cpu")
    assert want[0].item() != released_shift().S.item() and want[3].item() == 5
    for got, expected in zip(steps(CUDA), want, strict=True):
        th.testing.assert_close(got, expected, rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------------------------------------
# Replay batches through pinned memory
# ------------------------------------------------------------------------------------------------
@pytest.fixture(params=[FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer])
def cpu_and_cuda_buffers(request):
    """The same wrapped 100-slot buffer of 3 envs (8x8 frames) on the CPU and on CUDA."""
    cpu = request.param(
        300, image_space(3, 3, 8), ACTIONS, "cpu", 3, n_steps=3, gamma=0.9, min_episode_length=1
    )
    sim = StackedEnvs(np.random.default_rng(0), 3, 3, 3, max_len=12, hw=8)
    for _ in range(140):
        cpu.add(*sim.step()[0])
    gpu = copy.deepcopy(cpu)
    gpu.device = CUDA
    return cpu, gpu


def assert_same_batch(got, want):
    for field in want._fields:
        a, b = getattr(want, field), getattr(got, field)
        if isinstance(a, np.ndarray):  # the prioritised buffer's indices
            np.testing.assert_array_equal(b, a)
        else:
            assert b.device.type == CUDA.type and b.dtype == a.dtype and th.equal(b.cpu(), a), field


def test_pinned_batches_equal_cpu_batches(cpu_and_cuda_buffers):
    cpu, gpu = cpu_and_cuda_buffers
    batches = []
    for seed in range(6):  # each staging buffer is written again two batches later
        np.random.seed(seed)
        want = cpu.sample(64)
        np.random.seed(seed)
        batches.append((gpu.sample(64), want))
    inds = np.arange(100)
    envs = inds % 3
    keep = cpu.sampleable(inds, envs)
    assert keep.sum() > 80
    inds, envs = inds[keep], envs[keep]
    batches.append((gpu._get_samples(inds, env_indices=envs), cpu._get_samples(inds, env_indices=envs)))
    batches.append(
        (gpu._get_samples(inds, FakeVecNormalize(), envs), cpu._get_samples(inds, FakeVecNormalize(), envs))
    )
    th.cuda.synchronize()
    for got, want in batches:
        assert_same_batch(got, want)
    rings = gpu.staging._rings
    assert all(b.host.is_pinned() for ring in rings.values() for b in ring)
    names = {"observations", "next_observations", "actions", "dones", "rewards", "discounts"}
    if isinstance(gpu, PrioritizedFrameStackNStepReplayBuffer):
        names.add("weights")
    # six batches of 64 took turns in two buffers per entry, allocated once
    assert {name for (name, shape, _), ring in rings.items() if shape[0] == 64 and len(ring) == 2} == names


def test_sampling_does_not_wait_for_the_device(cpu_and_cuda_buffers):
    cpu, gpu = cpu_and_cuda_buffers
    for _ in range(2):  # both staging buffers of each entry allocated
        gpu.sample(64)
    th.cuda.synchronize()
    th.cuda._sleep(200_000_000)  # ~0.1 s of GPU work queued ahead of the copies
    np.random.seed(0)
    got = gpu.sample(64)
    assert not th.cuda.current_stream().query()  # sample returned while the stream was still busy
    np.random.seed(0)
    want = cpu.sample(64)
    th.cuda.synchronize()
    assert_same_batch(got, want)


def test_staging_waits_for_the_copy_in_flight_before_reuse():
    staging = PinnedStaging(CUDA, depth=1)
    ones, twos = np.ones((32, 1024, 1024), np.uint8), np.full((32, 1024, 1024), 2, np.uint8)
    staging.to_device("x", ones)
    th.cuda.synchronize()
    th.cuda._sleep(200_000_000)  # the next copy starts only after ~0.1 s
    first = staging.to_device("x", ones)
    start = time.perf_counter()
    second = staging.to_device("x", twos)  # its one buffer is rewritten only once `first` has left it
    waited = time.perf_counter() - start
    th.cuda.synchronize()
    assert bool((first == 1).all()) and bool((second == 2).all())
    assert waited > 0.01
    ring = staging._rings[("x", (32, 1024, 1024), np.dtype(np.uint8))]
    assert len(ring) == 1


# ------------------------------------------------------------------------------------------------
# The fast path and A-LIX on CUDA
# ------------------------------------------------------------------------------------------------
def finite_update(model, losses):
    model.learn(FILL)
    model.train(gradient_steps=1, batch_size=BATCH)
    logs = model.logger.name_to_value
    for key in losses:
        assert np.isfinite(logs[key]), key
    assert all(
        bool(th.isfinite(t).all()) for t in model.policy.state_dict().values() if t.is_floating_point()
    )


@pytest.mark.parametrize("fast", [{}, FAST], ids=["float32", "bf16"])
def test_td3_alix_update_on_cuda(fast):
    model = small_td3(CUDA, TD3ALIX, policy_kwargs=dict(hidden_dim=32), **fast)
    s_before = model.encoder.adaptive_shift.S.item()
    finite_update(model, ["train/critic_loss", "train/actor_loss", "train/q_mean"])
    s_after = model.encoder.adaptive_shift.S
    assert s_after.device.type == CUDA.type and s_after.item() != s_before  # the dual step ran on the device


@pytest.mark.parametrize("fast", [{}, FAST], ids=["float32", "bf16"])
def test_dqn_alix_update_on_cuda(fast):
    model = small_dqn(CUDA, policy_kwargs=dict(hidden_dim=32), **fast)
    finite_update(model, ["train/loss"])


# ------------------------------------------------------------------------------------------------
# Host synchronisations of a compiled update
# ------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def host_syncs():
    """The host synchronisations torch makes inside the block, each as ``file:line`` of the Python code
    that made it. Torch's sync debug mode warns at each of its CUDA calls that block the host on the
    device (a copy to pageable host memory, ``.item()``, ``.tolist()``, ``nonzero``, a stream sync) and
    the warning names the Python line; a profiler's sync events would count them too, but not say
    whose they are."""
    syncs: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        th.cuda.set_sync_debug_mode("warn")
        try:
            yield syncs
        finally:
            th.cuda.set_sync_debug_mode("default")
    syncs += [f"{Path(w.filename).name}:{w.lineno}" for w in caught if "synchronizing" in str(w.message)]


def test_compiled_td3_alix_updates_read_the_device_only_to_log():
    model = small_td3(CUDA, TD3ALIX, compile=True, policy_kwargs=dict(hidden_dim=32))
    model.learn(FILL)
    for _ in range(3):  # compiles, then inductor's CUDA graphs warm up, record, replay
        model.train(gradient_steps=1, batch_size=BATCH)
    th.cuda.synchronize()
    with host_syncs() as syncs:
        model.train(gradient_steps=3, batch_size=BATCH)
    # one read of the logged scalars at the end of train() (record_updates), none per update
    assert len(syncs) == 1 and syncs[0].startswith("log_keys.py:"), syncs
