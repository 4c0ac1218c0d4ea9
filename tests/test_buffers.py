"""FrameStackNStepReplayBuffer against a brute-force reference, SB3's own buffers and SB3 algorithms."""

import math
import pickle
from collections import namedtuple

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import (
    ACTIONS,
    BUFFER_CLASSES,
    FIELDS,
    FakeVecNormalize,
    StackedEnvs,
    assert_same_samples,
    image_space,
    time_limit,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3 import DQN, SAC
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

from sb3_alix import buffers as buffers_module
from sb3_alix.buffers import (
    FrameStackNStepReplayBuffer,
    PinnedStaging,
    PrioritizedFrameStackNStepReplayBuffer,
)


class NaiveBuffer:
    """Reference: full obs / next_obs per slot (same ring layout), n-step returns by walking the ring, and
    which transitions still have all their frames, from global transition and episode counters."""

    def __init__(self, size, n_envs, n_steps, gamma, k, n_start_frames, handle_timeout_termination=True):
        self.size, self.n_envs, self.n_steps, self.gamma, self.k = size, n_envs, n_steps, gamma, k
        self.n_start_frames, self.handle = n_start_frames, handle_timeout_termination
        self.slots = [[None] * n_envs for _ in range(size)]
        self.pos = self.count = 0
        self.episodes = [0] * n_envs
        self.open = [False] * n_envs
        self.step = [0] * n_envs

    def stored(self):
        return min(self.count, self.size)

    def add(self, args, interrupted):
        obs, next_obs, action, reward, done, infos = args
        for e in range(self.n_envs):
            if interrupted[e]:
                self.slots[(self.pos - 1) % self.size][e]["timeout"] = True
            if not self.open[e] or interrupted[e]:
                self.episodes[e] += 1
                self.step[e] = 0
            timeout = self.handle and infos[e]["TimeLimit.truncated"]
            self.slots[self.pos][e] = dict(
                obs=obs[e].copy(),
                next_obs=next_obs[e].copy(),
                action=action[e].copy(),
                reward=float(reward[e]),
                done=bool(done[e]),
                timeout=timeout,
                g=self.count,
                episode=self.episodes[e] - 1,
                step=self.step[e],
            )
            self.step[e] += 1
            self.open[e] = not (done[e] or timeout)
        self.count += 1
        self.pos = (self.pos + 1) % self.size

    def sampleable(self, i, e):
        if i >= self.stored():
            return False
        s = self.slots[i][e]
        frames_kept = s["g"] - min(s["step"], self.k) >= self.count - self.stored()
        start_kept = s["step"] >= self.k or s["episode"] >= self.episodes[e] - self.n_start_frames
        return frames_kept and start_kept

    def sample(self, i, e):
        newest = (self.pos - 1) % self.size
        ret = 0.0
        for t in range(self.n_steps):
            s = self.slots[(i + t) % self.size][e]
            ret += self.gamma**t * s["reward"]
            if s["done"] or s["timeout"] or (i + t) % self.size == newest:
                break
        first = self.slots[i][e]
        return dict(
            observations=first["obs"],
            actions=first["action"],
            next_observations=s["next_obs"],
            dones=float(s["done"] and not s["timeout"]),
            rewards=ret,
            discounts=self.gamma ** (t + 1),
        )


def all_pairs(n_slots, n_envs):
    return np.repeat(np.arange(n_slots), n_envs), np.tile(np.arange(n_envs), n_slots)


def assert_matches_naive(buf, naive):
    """Same sampleable set, and identical samples for every sampleable (slot, env)."""
    inds, envs = all_pairs(naive.stored(), naive.n_envs)
    mask = buf.sampleable(inds, envs)
    expected = [naive.sampleable(i, e) for i, e in zip(inds, envs, strict=True)]
    np.testing.assert_array_equal(mask, expected)
    inds, envs = inds[mask], envs[mask]
    got = buf._get_samples(inds, env_indices=envs)
    want = [naive.sample(i, e) for i, e in zip(inds, envs, strict=True)]
    for field in ("observations", "actions", "next_observations", "dones"):
        np.testing.assert_array_equal(
            getattr(got, field).numpy().reshape(len(inds), -1), [np.ravel(w[field]) for w in want]
        )
    for field in ("rewards", "discounts"):
        np.testing.assert_allclose(
            getattr(got, field).numpy()[:, 0], [w[field] for w in want], rtol=1e-5, atol=1e-6
        )


@settings(max_examples=100, deadline=None, database=None)
@given(
    n_envs=st.sampled_from([1, 3]),
    k=st.integers(1, 4),
    c=st.sampled_from([1, 3]),
    extra_slots=st.integers(1, 16),
    n_steps=st.integers(1, 4),
    max_len=st.integers(1, 15),
    min_episode_length=st.sampled_from([1, 3, 25]),
    handle_timeout_termination=st.booleans(),
    p_interrupt=st.sampled_from([0.0, 0.1]),
    seed=st.integers(0, 2**32 - 1),
)
def test_matches_naive_reference(
    n_envs,
    k,
    c,
    extra_slots,
    n_steps,
    max_len,
    min_episode_length,
    handle_timeout_termination,
    p_interrupt,
    seed,
):
    rng = np.random.default_rng(seed)
    size = k + extra_slots
    buf = FrameStackNStepReplayBuffer(
        size * n_envs,
        image_space(k, c),
        ACTIONS,
        device="cpu",
        n_envs=n_envs,
        handle_timeout_termination=handle_timeout_termination,
        n_steps=n_steps,
        gamma=0.9,
        frame_stack=k,
        min_episode_length=min_episode_length,
    )
    assert buf.n_start_frames == math.ceil(size / min_episode_length)
    naive = NaiveBuffer(size, n_envs, n_steps, 0.9, k, buf.n_start_frames, handle_timeout_termination)
    sim = StackedEnvs(rng, n_envs, k, c, max_len, p_interrupt=p_interrupt)
    for t in range(4 * size + int(rng.integers(0, size))):  # wraps around several times
        args, interrupted = sim.step()
        buf.add(*args)
        naive.add(args, interrupted)
        if t % 3 == 0:
            assert_matches_naive(buf, naive)
    assert_matches_naive(buf, naive)


def fill_with_sb3(n_steps, n_envs=3, size=30, n_adds=20, seed=0):
    """Our buffer and SB3's (ReplayBuffer for n_steps=1, else NStepReplayBuffer) fed the same steps."""
    space = image_space(3, 3)
    ours = FrameStackNStepReplayBuffer(
        size * n_envs,
        space,
        ACTIONS,
        "cpu",
        n_envs,
        n_steps=n_steps,
        gamma=0.9,
        frame_stack=3,
        min_episode_length=1,
    )
    if n_steps == 1:
        sb3 = ReplayBuffer(size * n_envs, space, ACTIONS, "cpu", n_envs)
    else:
        sb3 = NStepReplayBuffer(size * n_envs, space, ACTIONS, "cpu", n_envs, n_steps=n_steps, gamma=0.9)
    sim = StackedEnvs(np.random.default_rng(seed), n_envs, 3, 3, max_len=8)
    for _ in range(n_adds):
        args, _ = sim.step()
        ours.add(*args)
        sb3.add(*args)
    return ours, sb3


@pytest.mark.parametrize("n_steps", [1, 3])
def test_sample_equals_sb3_before_wrap_same_seed(n_steps):
    ours, sb3 = fill_with_sb3(n_steps, n_adds=25)
    for seed in range(5):
        np.random.seed(seed)
        want = sb3.sample(64)
        np.random.seed(seed)
        got = ours.sample(64)
        assert_same_samples(got, want, FIELDS + (("discounts",) if n_steps > 1 else ()))
        if n_steps == 1:
            assert th.all(got.discounts == np.float32(0.9))


@pytest.mark.parametrize("n_steps", [1, 3])
def test_get_samples_equal_sb3_after_wrap(n_steps):
    ours, sb3 = fill_with_sb3(n_steps, n_adds=97)
    inds = np.repeat(np.arange(30), 4)
    np.random.seed(1)
    envs = np.random.randint(0, 3, size=inds.shape)  # the draw SB3's _get_samples makes after this seed
    np.random.seed(1)
    want = sb3._get_samples(inds)
    keep = ours.sampleable(inds, envs)
    assert (~keep).sum() > 0 and set(inds[~keep]) <= {(ours.pos + a) % 30 for a in range(3)}  # oldest 3 only
    got = ours._get_samples(inds[keep], env_indices=envs[keep])
    for field in FIELDS + (("discounts",) if n_steps > 1 else ()):
        assert th.equal(getattr(got, field), getattr(want, field)[th.as_tensor(keep)]), field


def one_env_buffer(k=3, size=12, n_steps=1, min_episode_length=1, cls=FrameStackNStepReplayBuffer, **kwargs):
    return cls(
        size,
        image_space(k, 1),
        ACTIONS,
        "cpu",
        n_steps=n_steps,
        gamma=0.5,
        frame_stack=k,
        min_episode_length=min_episode_length,
        **kwargs,
    )


def play(buf, frames, rewards=None, end=None, k=3, first_reset=True):
    """Add one episode over ``frames`` (frames[0] the reset frame); ``end`` in {None, "terminated",
    "truncated"} sets how its last step ends. Returns the stacks it produced."""
    stacks = [np.concatenate([frames[0]] * k)]
    for t, f in enumerate(frames[1:]):
        stacks.append(np.concatenate([stacks[-1][1:], f]))
        last = t == len(frames) - 2
        done = last and end is not None
        reward = 1.0 if rewards is None else rewards[t]
        info = {"TimeLimit.truncated": last and end == "truncated"}
        buf.add(
            stacks[-2][None], stacks[-1][None], np.zeros((1, 2)), np.array([reward]), np.array([done]), [info]
        )
    return stacks


def frames_of(values):
    return [np.full((1, 3, 3), v, np.uint8) for v in values]


def test_episode_start_padding():
    buf = one_env_buffer()
    stacks = play(buf, frames_of([10, 11, 12, 13]), end="terminated")
    play(buf, frames_of([20, 21]), end="terminated")
    s = buf._get_samples(np.array([0, 1, 2, 3]), env_indices=np.zeros(4, int))
    obs = s.observations.numpy()[:, :, 0, 0]
    nxt = s.next_observations.numpy()[:, :, 0, 0]
    np.testing.assert_array_equal(obs, [[10, 10, 10], [10, 10, 11], [10, 11, 12], [20, 20, 20]])
    np.testing.assert_array_equal(nxt, [[10, 10, 11], [10, 11, 12], [11, 12, 13], [20, 20, 21]])
    np.testing.assert_array_equal(s.observations.numpy()[2], stacks[2])


@pytest.mark.parametrize(
    "end,handle,done", [("terminated", True, 1.0), ("truncated", True, 0.0), ("truncated", False, 1.0)]
)
def test_truncation_bootstraps_termination_does_not(end, handle, done):
    buf = one_env_buffer(n_steps=3, handle_timeout_termination=handle)
    play(buf, frames_of([1, 2, 3]), rewards=[1.0, 2.0], end=end)  # two steps
    play(buf, frames_of([7, 8, 9, 10]), end="terminated")
    s = buf._get_samples(np.array([0, 1]), env_indices=np.zeros(2, int))
    np.testing.assert_allclose(s.rewards.numpy()[:, 0], [1 + 0.5 * 2, 2])
    np.testing.assert_allclose(s.discounts.numpy()[:, 0], [0.25, 0.5])
    np.testing.assert_array_equal(s.dones.numpy()[:, 0], [done, done])
    # bootstraps from (or ends at) the episode's own last next_obs, never the next episode's
    np.testing.assert_array_equal(s.next_observations.numpy()[:, :, 0, 0], [[1, 2, 3]] * 2)


def test_current_episode_sampleable_and_truncated_at_newest():
    buf = one_env_buffer(n_steps=3)
    play(buf, frames_of([1, 2, 3]), rewards=[1.0, 2.0])  # unfinished
    s = buf._get_samples(np.array([0, 1]), env_indices=np.zeros(2, int))
    np.testing.assert_allclose(s.rewards.numpy()[:, 0], [2.0, 2.0])
    np.testing.assert_allclose(s.discounts.numpy()[:, 0], [0.25, 0.5])
    np.testing.assert_array_equal(s.dones.numpy()[:, 0], [0, 0])
    np.testing.assert_array_equal(s.next_observations.numpy()[:, :, 0, 0], [[1, 2, 3]] * 2)


def test_write_head_never_crossed_after_wrap():
    buf = one_env_buffer(size=8, n_steps=3)
    play(buf, frames_of(range(1, 22)))  # one unfinished 20-step episode over an 8-slot ring
    oldest = [buf.pos, (buf.pos + 1) % 8, (buf.pos + 2) % 8]
    mask = buf.sampleable(np.arange(8), np.zeros(8, int))
    assert sorted(np.flatnonzero(~mask)) == sorted(oldest)  # their oldest frames were overwritten
    with pytest.raises(ValueError, match="not sampleable"):
        buf._get_samples(np.array(oldest[:1]), env_indices=np.zeros(1, int))
    np.random.seed(0)
    obs = buf.sample(500).observations.numpy()[:, :, 0, 0]
    steps_seen = set(obs[:, -1].tolist())
    assert steps_seen == set(range(16, 21))  # the 5 intact transitions, all of them, no others
    np.testing.assert_array_equal(obs[:, 0], obs[:, -1] - 2)
    s = buf._get_samples(np.array([(buf.pos - 1) % 8]), env_indices=np.zeros(1, int))
    # the newest transition: its window ends there, never past the write head
    np.testing.assert_array_equal(s.next_observations.numpy()[0, :, 0, 0], [19, 20, 21])


@pytest.mark.parametrize("tail_windows", [True, False])
def test_tail_windows_after_wrap(tail_windows):
    """A wrapped ring: an old episode's last transition (still intact) and the newest two are window
    starts only with tail_windows=True; windows never run past the newest slot either way."""
    buf = one_env_buffer(size=12, n_steps=3, tail_windows=tail_windows)
    play(buf, frames_of(range(1, 8)), end="truncated")  # 6 steps: slots 0-5
    play(buf, frames_of(range(11, 20)))  # 8 steps, unfinished: slots 6-11, 0, 1 (pos 2)
    # slots 2-4 lost frames to the write head; 5 is the first episode's last step; 0, 1 the newest
    expected = [0, 1, 5, 6, 7, 8, 9, 10, 11] if tail_windows else [6, 7, 8, 9, 10, 11]
    np.testing.assert_array_equal(np.flatnonzero(buf.sampleable(np.arange(12), np.zeros(12, int))), expected)
    s = buf._get_samples(np.array([10, 11]), env_indices=np.zeros(2, int))
    np.testing.assert_allclose(s.discounts.numpy()[:, 0], [0.125, 0.125])
    np.testing.assert_array_equal(s.next_observations.numpy()[:, :, 0, 0], [[16, 17, 18], [17, 18, 19]])


def test_overwritten_start_frames_only_lose_episode_beginnings():
    buf = one_env_buffer(size=12, min_episode_length=12)  # a single start frame kept
    play(buf, frames_of(range(10, 16)), end="terminated")  # 5 steps
    play(buf, frames_of(range(20, 24)), end="truncated")  # 3 steps: its start replaces the first one's
    mask = buf.sampleable(np.arange(8), np.zeros(8, int))
    np.testing.assert_array_equal(mask, [0, 0, 0, 1, 1, 1, 1, 1])  # steps 0-2 of episode 1 need frame 10
    s = buf._get_samples(np.array([3, 4, 5]), env_indices=np.zeros(3, int))
    np.testing.assert_array_equal(
        s.observations.numpy()[:, :, 0, 0], [[11, 12, 13], [12, 13, 14], [20, 20, 20]]
    )


def test_interrupted_episode_is_truncated_not_merged():
    buf = one_env_buffer(n_steps=3)
    play(buf, frames_of([1, 2, 3]), rewards=[1.0, 1.0])  # 2 steps, no done: then the env is reset
    play(buf, frames_of([7, 8, 9]), rewards=[5.0, 5.0])
    s = buf._get_samples(np.array([0, 1]), env_indices=np.zeros(2, int))
    np.testing.assert_allclose(s.rewards.numpy()[:, 0], [1.5, 1.0])
    np.testing.assert_array_equal(s.dones.numpy()[:, 0], [0, 0])
    np.testing.assert_array_equal(s.next_observations.numpy()[:, :, 0, 0], [[1, 2, 3]] * 2)


@pytest.mark.parametrize("cls", BUFFER_CLASSES)
def test_sample_with_no_sampleable_window_raises_promptly(cls):
    """Stored transitions but no 3-step window (a loaded model's fresh buffer): ValueError, not a hang."""
    buf = one_env_buffer(n_steps=3, tail_windows=False, cls=cls)
    with time_limit(10), pytest.raises(ValueError, match="no sampleable transition: 0 stored per env"):
        buf.sample(4)
    play(buf, frames_of([1, 2, 3]))  # 2 transitions of an unfinished episode
    assert not buf.can_sample()
    state = r"2 stored per env \(n_envs=1, n_steps=3, tail_windows=False\) and one needs 3 stored transitions"
    with time_limit(10), pytest.raises(ValueError, match=state):
        buf.sample(4)
    play(buf, frames_of([5, 6, 7, 8]))  # the first episode is closed; slot 2 starts the only window
    assert buf.can_sample()
    with time_limit(10):
        obs = buf.sample(64).observations.numpy()[:, :, 0, 0]
    np.testing.assert_array_equal(obs, [[5, 5, 5]] * 64)


@pytest.mark.parametrize("cls", BUFFER_CLASSES)
@pytest.mark.parametrize("rounds", [0, buffers_module.REDRAW_ROUNDS])
def test_redraws_end_in_the_rejection_distribution(monkeypatch, cls, rounds):
    """3 of 25 stored transitions sampleable: the draws left after the redraw rounds (all of them with
    0 rounds) come from the exact sampleable set, uniformly or in proportion to the priorities."""
    monkeypatch.setattr(buffers_module, "REDRAW_ROUNDS", rounds)
    prioritized = cls is PrioritizedFrameStackNStepReplayBuffer
    per = {"alpha": 1.0} if prioritized else {}  # P(i) proportional to the priority itself
    buf = one_env_buffer(size=40, n_steps=3, tail_windows=False, cls=cls, **per)
    for e in range(10):
        play(buf, frames_of([10 + e, 10, 10]), end="terminated")  # 2-step episodes: no 3-step window
    play(buf, frames_of([50, 51, 52, 53, 54, 55]))  # slots 20-24, windows at 20, 21, 22
    np.testing.assert_array_equal(
        np.flatnonzero(buf.sampleable(np.arange(25), np.zeros(25, int))), [20, 21, 22]
    )
    want = np.full(3, 1 / 3)
    if prioritized:
        buf.update_priorities(np.array([20, 21, 22]), np.zeros(3, int), np.array([1.0, 2.0, 3.0]))
        want = np.array([1.0, 2.0, 3.0]) / 6
    np.random.seed(0)
    with time_limit(10):
        obs = buf.sample(6000).observations.numpy()[:, -1, 0, 0]
    assert set(obs.tolist()) <= {50, 51, 52}
    freq = np.bincount(obs - 50, minlength=3) / obs.size
    np.testing.assert_allclose(freq, want, atol=0.03)  # over 4.5 standard deviations of 6000 draws


def test_can_sample_checks_only_the_newest_slots_once_warm(monkeypatch):
    """A warm buffer answers from its newest RECENT_SLOTS slots (no pass over its capacity); the whole
    buffer is checked only when none of them is sampleable, and the answer is exact."""
    buf = one_env_buffer(size=1000, n_steps=3, tail_windows=False)
    checked = []
    real = buf.sampleable
    monkeypatch.setattr(buf, "sampleable", lambda inds, envs: checked.append(len(inds)) or real(inds, envs))
    play(buf, frames_of(range(0, 200)))  # one unfinished 199-step episode
    play(buf, frames_of(range(0, 200)))  # ... interrupted, and another
    assert buf.can_sample() and checked == [buffers_module.RECENT_SLOTS]
    checked.clear()
    for e in range(40):  # 80 newest slots without a window: the older ones still have some
        play(buf, frames_of([e, e + 1, e + 2]), end="terminated")
    assert buf.can_sample() and checked == [buffers_module.RECENT_SLOTS, buf.size()]
    short = one_env_buffer(size=1000, n_steps=3, tail_windows=False)
    for e in range(40):
        play(short, frames_of([e, e + 1, e + 2]), end="terminated")
    assert not short.can_sample()


@settings(max_examples=30, deadline=None, database=None)
@given(
    n_envs=st.sampled_from([1, 3]),
    n_steps=st.integers(1, 4),
    max_len=st.integers(1, 6),
    tail_windows=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_can_sample_is_exact(n_envs, n_steps, max_len, tail_windows, seed):
    """can_sample() equals "some stored (slot, env) is sampleable" while a 100-slot ring fills and wraps."""
    buf = FrameStackNStepReplayBuffer(
        100 * n_envs,
        image_space(3, 1),
        ACTIONS,
        "cpu",
        n_envs=n_envs,
        n_steps=n_steps,
        frame_stack=3,
        tail_windows=tail_windows,
    )
    sim = StackedEnvs(np.random.default_rng(seed), n_envs, 3, 1, max_len, p_interrupt=0.1)
    for _ in range(250):
        args, _ = sim.step()
        buf.add(*args)
        assert buf.can_sample() == buf.sampleable(*all_pairs(buf.size(), n_envs)).any()


def test_add_rejects_zero_padding_and_unshifted_stacks():
    buf = one_env_buffer()
    frame = np.full((1, 3, 3), 5, np.uint8)
    zero_padded = np.concatenate([np.zeros_like(frame)] * 2 + [frame])[None]
    nxt = np.concatenate([zero_padded[0, 1:], frame])[None]
    args = (np.zeros((1, 2)), np.ones(1), np.zeros(1, bool), [{}])
    with pytest.raises(ValueError, match="repeated frame_stack times"):
        buf.add(zero_padded, nxt, *args)
    reset = np.concatenate([frame] * 3)[None]
    with pytest.raises(ValueError, match="shifted by one frame"):
        buf.add(reset, reset[:, ::-1] + 1, *args)


def test_vec_normalize_env_is_applied():
    ours, _ = fill_with_sb3(3, n_adds=25)
    np.random.seed(3)
    raw = ours.sample(16)
    np.random.seed(3)
    normed = ours.sample(16, env=FakeVecNormalize())
    assert th.allclose(normed.observations, raw.observations.float() / 255)
    assert th.allclose(normed.next_observations, raw.next_observations.float() / 255)
    assert th.allclose(normed.rewards, raw.rewards * 2)
    assert th.equal(normed.dones, raw.dones) and th.equal(normed.discounts, raw.discounts)


def test_memory_per_transition_vs_sb3():
    for shape, action_space in [
        ((9, 84, 84), gym.spaces.Box(-1, 1, (6,), np.float32)),
        ((4, 84, 84), gym.spaces.Discrete(6)),
    ]:
        k = 3 if shape[0] == 9 else 4
        space = gym.spaces.Box(0, 255, shape, np.uint8)
        frame_bytes = shape[0] // k * shape[1] * shape[2]
        ours = FrameStackNStepReplayBuffer(20_000, space, action_space, "cpu", n_steps=3, frame_stack=k)
        ours_per = ours.nbytes / ours.buffer_size
        sb3 = ReplayBuffer(1_000, space, action_space, "cpu")
        sb3_bytes = sum(
            a.nbytes for a in (sb3.observations, sb3.next_observations, sb3.actions, sb3.rewards, sb3.dones)
        )
        sb3_per = (sb3_bytes + sb3.timeouts.nbytes) / sb3.buffer_size
        assert ours_per <= 1.05 * frame_bytes
        assert sb3_per >= 2 * k * frame_bytes
        assert sb3_per / ours_per > 1.9 * k


def test_too_large_buffer_raises_before_allocating(monkeypatch):
    space = image_space(3, 3, 84)
    with pytest.raises(MemoryError, match=r"needs \d+ bytes .* but only \d+ bytes"):
        FrameStackNStepReplayBuffer(10**13, space, ACTIONS, "cpu")  # petabytes: numpy would fail differently
    allocated = FrameStackNStepReplayBuffer(100, space, ACTIONS, "cpu").nbytes
    monkeypatch.setattr(buffers_module.psutil, "virtual_memory", lambda: namedtuple("vm", "available")(10**6))
    with pytest.raises(MemoryError, match=rf"needs {allocated} bytes .* only 1000000 bytes"):
        FrameStackNStepReplayBuffer(
            100, space, ACTIONS, "cpu"
        )  # the estimate is exactly what it would allocate


@pytest.mark.parametrize(
    "kwargs,name,allowed",
    [
        (
            dict(observation_space=gym.spaces.Box(0, 1, (9, 4, 4), np.float32)),
            "observation_space",
            "uint8 Box",
        ),
        (
            dict(observation_space=gym.spaces.Box(0, 255, (36,), np.uint8)),
            "observation_space",
            "3-D uint8 Box",
        ),
        (dict(observation_space=gym.spaces.Box(0, 255, (8, 4, 4), np.uint8)), "frame_stack", "8 channels"),
        (dict(optimize_memory_usage=True), "optimize_memory_usage", "False"),
        (dict(frame_stack=0), "frame_stack", ">= 1"),
        (dict(n_steps=0), "n_steps", ">= 1"),
        (dict(gamma=1.5), "gamma", "[0, 1]"),
        (dict(min_episode_length=0), "min_episode_length", ">= 1"),
        (dict(buffer_size=6, n_envs=2), "buffer_size", ">= 8"),
        (dict(tail_windows=1), "tail_windows", "a bool"),
    ],
)
def test_bad_arguments_raise(kwargs, name, allowed):
    args = dict(buffer_size=100, observation_space=image_space(3, 3, 4), action_space=ACTIONS, device="cpu")
    with pytest.raises(ValueError) as refused:
        FrameStackNStepReplayBuffer(**{**args, **kwargs})
    assert refused.value.name == name and allowed in refused.value.allowed, refused.value


def test_pickle_round_trip_identical_samples():
    ours, _ = fill_with_sb3(3, n_adds=97)
    copy = pickle.loads(pickle.dumps(ours))
    for buf in (ours, copy):  # keep writing: the per-env episode state survived too
        sim = StackedEnvs(np.random.default_rng(5), 3, 3, 3, max_len=8)
        for _ in range(3):
            args, _ = sim.step()
            buf.add(*args)
    np.random.seed(0)
    a = ours.sample(128)
    np.random.seed(0)
    b = copy.sample(128)
    assert_same_samples(a, b, FIELDS + ("discounts",))


HW = 12  # frames large enough that a pickle's size is mostly frames


def filled(cls, n_envs, n_adds, size=40, seed=0):
    """A buffer of ``size`` transitions per env, fed ``n_adds`` steps of ``StackedEnvs`` (``size`` and
    fewer steps leave it partly filled; more wrap its ring)."""
    buf = cls(size * n_envs, image_space(3, 3, HW), ACTIONS, "cpu", n_envs, n_steps=3, frame_stack=3,
              min_episode_length=4)  # fmt: skip
    sim = StackedEnvs(np.random.default_rng(seed), n_envs, 3, 3, max_len=8, hw=HW, p_interrupt=0.1)
    for _ in range(n_adds):
        buf.add(*sim.step()[0])
    return buf, sim


@pytest.mark.parametrize("cls", BUFFER_CLASSES)
@pytest.mark.parametrize("n_envs", [1, 3])
@pytest.mark.parametrize("n_adds", [25, 97], ids=["partial", "wrapped"])
def test_pickle_holds_the_stored_rows_and_samples_bitwise_as_the_original(cls, n_envs, n_adds):
    buf, sim = filled(cls, n_envs, n_adds)
    if cls is PrioritizedFrameStackNStepReplayBuffer:
        np.random.seed(3)
        buf.update_priorities(
            *np.divmod(np.arange(buf.size() * n_envs), n_envs), np.random.rand(buf.size() * n_envs)
        )
    data = pickle.dumps(buf)
    copy = pickle.loads(data)
    for name, value in vars(buf).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, getattr(copy, name)), name
    empty = filled(cls, n_envs, 0)[0]
    stored = (buf.size() + buf.stored_start_rows()) * n_envs * math.prod(buf.frame_shape)
    stored += sum(getattr(buf, name)[: buf.size()].nbytes for name in cls.SLOT_ARRAYS)
    assert stored <= len(data) - len(pickle.dumps(empty)) < stored + 1000  # what it holds, not its capacity
    for other in (buf, copy):  # both keep writing the same steps and sample the same batches
        again = StackedEnvs(np.random.default_rng(9), n_envs, 3, 3, max_len=8, hw=HW)
        again.__dict__.update({k: v.copy() if isinstance(v, np.ndarray) else v for k, v in vars(sim).items()
                               if k != "rng"})  # fmt: skip
        for _ in range(30):
            other.add(*again.step()[0])
        np.random.seed(0)
        batches = [other.sample(64) for _ in range(3)]
        if other is buf:
            expected = batches
    for a, b in zip(expected, batches, strict=True):
        assert_same_samples(
            a, b, FIELDS + ("discounts",) + (("weights",) if cls is not FrameStackNStepReplayBuffer else ())
        )


def test_cpu_batches_share_the_sampled_arrays():
    """On the CPU no staging: each batch entry is the sampled numpy array itself (SB3's ``to_torch(copy=False)``)."""
    ours, _ = fill_with_sb3(3, n_adds=25)
    assert ours.staging is None
    returns = np.arange(6, dtype=np.float32).reshape(3, 2)
    tensor = ours._to_device("rewards", returns)
    assert (
        tensor.device.type == "cpu" and not tensor.is_pinned() and np.shares_memory(tensor.numpy(), returns)
    )


def test_stacks_gathered_into_a_given_array():
    """The gather the CUDA path writes into pinned memory, against a loop over the frames."""
    ours, _ = fill_with_sb3(3, n_adds=97)
    rng = np.random.default_rng(0)
    rows = rng.integers(0, len(ours.frames), (16, 3))
    envs = rng.integers(0, 3, (16, 1))
    naive = np.stack(
        [np.concatenate([ours.frames[r, e] for r in row]) for row, (e,) in zip(rows, envs, strict=True)]
    )
    out = np.empty((16, *ours.obs_shape), np.uint8)
    assert ours._gather_stacks(rows, envs, out=out) is out
    assert np.array_equal(out, naive) and np.array_equal(ours._gather_stacks(rows, envs), naive)
    strided = np.empty((16, ours.obs_shape[0] * 2, *ours.obs_shape[1:]), np.uint8)[:, ::2]
    with pytest.raises(ValueError, match="out must be C-contiguous"):
        ours._gather_stacks(rows, envs, out=strided)


def test_staging_follows_the_device_and_is_left_out_of_pickles():
    """SB3's ``load_replay_buffer`` sets ``device`` on a loaded buffer: the staging follows it (no CUDA
    call happens before a batch is staged)."""
    ours, _ = fill_with_sb3(3)
    ours.device = th.device("cuda")
    staging = ours.staging
    assert (
        isinstance(staging, PinnedStaging) and staging.device == th.device("cuda") and ours.staging is staging
    )
    ours.device = th.device("cuda", 1)
    assert ours.staging is not staging and ours.staging.device == th.device("cuda", 1)
    copy = pickle.loads(pickle.dumps(ours))
    assert copy.__dict__["_staging"] is None and copy.staging.device == th.device("cuda", 1)
    ours.device = copy.device = th.device("cpu")
    assert ours.staging is None and copy.staging is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(device="cpu"), "PinnedStaging needs a CUDA device, got device='cpu'"),
        (dict(device="cuda", depth=0), "depth must be a positive int, got 0"),
    ],
)
def test_staging_arguments_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PinnedStaging(**kwargs)


class StackedFrameEnv(gym.Env):
    """Random frames stacked ``k`` deep, the first frame repeated at reset; random terminations and a time limit."""

    def __init__(self, k=3, c=1, continuous=False, max_steps=9):
        self.k, self.c, self.max_steps = k, c, max_steps
        self.observation_space = gym.spaces.Box(0, 255, (k * c, 36, 36), np.uint8)
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32) if continuous else gym.spaces.Discrete(3)

    def _frame(self):
        return self.np_random.integers(0, 256, (self.c, 36, 36), dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.stack = np.concatenate([self._frame()] * self.k)
        return self.stack.copy(), {}

    def step(self, action):
        self.t += 1
        self.stack = np.concatenate([self.stack[self.c :], self._frame()])
        terminated = bool(self.np_random.random() < 0.1)
        return self.stack.copy(), float(self.np_random.random()), terminated, self.t >= self.max_steps, {}


def test_dqn_learns_saves_and_reloads_buffer(tmp_path, one_torch_thread):
    kwargs = dict(
        buffer_size=64,
        learning_starts=16,
        batch_size=8,
        train_freq=4,
        replay_buffer_class=FrameStackNStepReplayBuffer,
        replay_buffer_kwargs=dict(n_steps=3, gamma=0.99, frame_stack=3),
        policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16)),
        seed=0,
        device="cpu",
    )
    model = DQN("CnnPolicy", StackedFrameEnv(), **kwargs)
    model.learn(100)  # wraps the 64-slot ring
    assert model.replay_buffer.full
    model.save_replay_buffer(tmp_path / "rb.pkl")
    other = DQN("CnnPolicy", StackedFrameEnv(), **kwargs)
    other.load_replay_buffer(tmp_path / "rb.pkl")
    assert isinstance(other.replay_buffer, FrameStackNStepReplayBuffer)
    np.random.seed(0)
    a = model.replay_buffer.sample(32)
    np.random.seed(0)
    b = other.replay_buffer.sample(32)
    assert_same_samples(a, b, FIELDS + ("discounts",))
    other.learn(40)  # a fresh env reset mid-episode: the stored episode is closed, not merged


def test_sac_with_several_envs(one_torch_thread):
    env = make_vec_env(lambda: StackedFrameEnv(k=2, c=3, continuous=True), n_envs=2, seed=0)
    model = SAC(
        "CnnPolicy",
        env,
        buffer_size=60,
        learning_starts=10,
        batch_size=8,
        replay_buffer_class=FrameStackNStepReplayBuffer,
        replay_buffer_kwargs=dict(n_steps=3, gamma=0.99, frame_stack=2),
        policy_kwargs=dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16)),
        seed=0,
        device="cpu",
    )
    model.learn(80)
    buf = model.replay_buffer
    assert buf.n_envs == 2 and buf.full
    sample = buf.sample(8)
    assert sample.observations.shape == (8, 6, 36, 36) and sample.discounts.shape == (8, 1)


@pytest.mark.parametrize("field", ["reward", "action"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_reward_or_action_is_caught_where_it_enters(field, bad):
    obs_space = gym.spaces.Box(0, 255, (6, 4, 4), np.uint8)
    buf = FrameStackNStepReplayBuffer(50, obs_space, ACTIONS, device="cpu", n_envs=2, frame_stack=2)
    frame = np.full((2, 3, 4, 4), 7, dtype=np.uint8)
    obs = np.concatenate([frame, frame], axis=1)
    next_obs = np.concatenate([frame, frame + 1], axis=1)
    good = dict(action=np.zeros((2, 2), np.float32), reward=np.ones(2))
    buf.add(obs, next_obs, good["action"], good["reward"], np.zeros(2), [{}, {}])
    before = (buf.pos, buf.frames.copy(), buf.rewards.copy())
    values = {k: v.copy() for k, v in good.items()}
    values[field].reshape(2, -1)[1, 0] = bad
    with pytest.raises(ValueError, match=f"non-finite {field}.*env 1"):
        buf.add(next_obs, np.concatenate([frame + 1, frame + 2], axis=1), values["action"], values["reward"],
                np.zeros(2), [{}, {}])  # fmt: skip
    assert (
        buf.pos == before[0]
        and np.array_equal(buf.frames, before[1])
        and np.array_equal(buf.rewards, before[2])
    )
