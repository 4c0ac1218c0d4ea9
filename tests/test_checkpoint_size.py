"""Checkpoints follow the replay's data: a checkpoint's size is the stored frames' whatever the buffer's
capacity, each checkpoint writes only the frames added since the previous one (hard-linking the older
segments), and a run resumed from one is bitwise equal to the uninterrupted run."""

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from equality import assert_equal
from helpers import ACTIONS, BUFFER_CLASSES, FIELDS, StackedEnvs, assert_same_samples, image_space
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_alix.buffers import (
    FrameStackNStepReplayBuffer,
    PrioritizedFrameStackNStepReplayBuffer,
    SegmentedPickle,
)
from sb3_alix.layout import list_checkpoints
from sb3_alix.runs.checkpoints import (
    FORMAT_VERSION,
    MANIFEST,
    CheckpointError,
    ResumableCheckpointCallback,
    find_checkpoint,
    restore_checkpoint,
    save_checkpoint,
)
from sb3_alix.td3_alix import TD3ALIX

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def assert_same_buffer(a: FrameStackNStepReplayBuffer, b: FrameStackNStepReplayBuffer) -> None:
    """Every array of the two buffers bitwise equal (of the start ring, the rows a stored transition may
    read), and the same batches under the same numpy seed."""
    assert np.array_equal(a.frames[: a.buffer_size], b.frames[: b.buffer_size])
    for env, (first, stop) in enumerate(zip(a.needed_starts(), a._n_starts, strict=True)):
        rows = a.buffer_size + np.arange(first, stop) % a.n_start_frames
        assert np.array_equal(a.frames[rows, env], b.frames[rows, env]), f"start frames of env {env}"
    for name, value in vars(a).items():
        if name == "frames":
            continue
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, getattr(b, name)), name
        elif name not in (
            "device",
            "_staging",
            "frame_segments",
            "segments_folder",
            "observation_space",
            "action_space",
        ):
            assert value == getattr(b, name), name
    np.random.seed(0)
    first = a.sample(64)
    np.random.seed(0)
    second = b.sample(64)
    extra = ("weights",) if isinstance(a, PrioritizedFrameStackNStepReplayBuffer) else ()
    assert_same_samples(first, second, FIELDS + ("discounts", *extra))


@pytest.mark.parametrize("cls", BUFFER_CLASSES)
@pytest.mark.parametrize("n_envs", [1, 3])
def test_segments_rebuild_the_buffer_bitwise_through_wraps(cls, n_envs, tmp_path):
    """Checkpoints after 0 to more than a ring of adds (40 slots per env, 10 start frames): the live
    segments plus a new one of the frames since rebuild every array; superseded segments are dropped."""
    hw, frame = 6, 3 * 6 * 6
    buf = cls(40 * n_envs, image_space(3, 3, hw), ACTIONS, "cpu", n_envs, n_steps=3, frame_stack=3,
              min_episode_length=4)  # fmt: skip
    sim = StackedEnvs(np.random.default_rng(0), n_envs, 3, 3, max_len=12, hw=hw, p_interrupt=0.05)
    for adds in [7, 0, 25, 3, 60, 19, 41]:
        starts_before = buf._n_starts.copy()
        for _ in range(adds):
            buf.add(*sim.step()[0])
        live = buf.live_segments()
        assert set(live) <= set(buf.frame_segments)
        new = buf.write_segment(tmp_path, after=live)
        starts = buf._n_starts - np.maximum(starts_before, buf.needed_starts())
        assert os.path.getsize(tmp_path / new.name) - 128 == (min(adds, 40) * n_envs + starts.sum()) * frame
        segments = (*live, new)
        copy = pickle.loads(pickle.dumps(SegmentedPickle(buf, segments, tmp_path)))
        assert copy.frame_segments == segments and copy.segments_folder == tmp_path
        buf.frame_segments, buf.segments_folder = segments, tmp_path
        assert_same_buffer(buf, copy)
    # the segments before the 60 adds hold no frame a stored transition reads (their start frames stay
    # in the ring: episodes are longer than min_episode_length)
    assert len(buf.frame_segments) <= 3


def training_env():
    return make_vec_env("pixel-reach", n_envs=1, seed=0)


def build(folder: Path, buffer_size: int):
    model = TD3ALIX(
        "CnnPolicy",
        training_env(),
        seed=0,
        buffer_size=buffer_size,
        learning_starts=100,
        batch_size=8,
        policy_kwargs=dict(hidden_dim=32),
    )
    return model, *run_callbacks(folder)


def run_callbacks(folder: Path):
    """The evaluation callback and the checkpoints, of a new or resumed run."""
    evaluation = EvalCallback(
        make_vec_env("pixel-reach", n_envs=1, seed=1), eval_freq=150, n_eval_episodes=2, log_path=str(folder),
        verbose=0,
    )  # fmt: skip
    checkpoints = ResumableCheckpointCallback(120, folder, keep=2, callbacks=[evaluation], verbose=0)
    return evaluation, checkpoints


def test_checkpoints_of_a_1m_buffer_hold_the_stored_frames_and_resume_bitwise(tmp_path):
    """A 1M-transition buffer of 3x32x32 frames (3.2 GB of capacity): each checkpoint writes the frames
    added since the previous one (~0.4 MB per 120 steps), and a run resumed from the second is bitwise
    equal to the uninterrupted one; the first checkpoint, pruned, leaves its segment to the later ones."""
    total = 400
    model, evaluation, checkpoints = build(tmp_path / "a", 1_000_000)
    model.learn(total, callback=[evaluation, checkpoints])
    buffer = model.replay_buffer
    frame = int(np.prod(buffer.frame_shape))
    assert buffer.frames.nbytes > 3e9
    second, third = list_checkpoints(tmp_path / "a")  # step 120 was pruned
    assert [s.name for s in buffer.frame_segments] == [
        "frames_0000000000-0000000120.npy", "frames_0000000120-0000000240.npy", "frames_0000000240-0000000360.npy"
    ]  # fmt: skip
    for checkpoint, previous in ((second, 1), (third, 2)):
        segments = sorted(checkpoint.glob("frames_*.npy"))
        assert len(segments) == previous + 1  # the earlier ones linked, not copied (step 120's kept alive)
        assert all(s.stat().st_nlink == 2 for s in segments[:-1])
        new = segments[-1]
        episodes = 120 // 50 + 1  # 50-step episodes: the start frames of those begun in the 120 steps
        assert 120 * frame < new.stat().st_size - 128 <= (120 + episodes) * frame
        # besides the new frames: the per-slot arrays up to size, the model and the run state
        assert (checkpoint / "replay_buffer.pkl").stat().st_size < 200_000  # of a 3.2 GB capacity
    assert os.path.samefile(
        second / "frames_0000000120-0000000240.npy", third / "frames_0000000120-0000000240.npy"
    )

    evaluation2, checkpoints2 = run_callbacks(tmp_path / "b")
    resumed, _ = restore_checkpoint(second, TD3ALIX, training_env(), [evaluation2])
    assert resumed.num_timesteps == 240
    resumed.learn(total - 240, callback=[evaluation2, checkpoints2], reset_num_timesteps=False)
    assert_equal(model.policy.state_dict(), resumed.policy.state_dict())
    assert_equal(model.critic.optimizer.state_dict(), resumed.critic.optimizer.state_dict())
    assert_equal(model.actor.optimizer.state_dict(), resumed.actor.optimizer.state_dict())
    stored = slice(0, buffer.size())
    assert np.array_equal(buffer.frames[stored], resumed.replay_buffer.frames[stored])
    starts = slice(buffer.buffer_size, buffer.buffer_size + buffer.stored_start_rows())
    assert np.array_equal(buffer.frames[starts], resumed.replay_buffer.frames[starts])
    for name in buffer.SLOT_ARRAYS:
        assert np.array_equal(getattr(buffer, name)[stored], getattr(resumed.replay_buffer, name)[stored]), (
            name
        )
    assert np.array_equal(evaluation.evaluations_results, evaluation2.evaluations_results)

    # a damaged segment of the newest checkpoint is named; --resume-fallback takes the previous one
    newest = third / "frames_0000000240-0000000360.npy"
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=f"{newest}.*corrupted"):
        find_checkpoint(tmp_path / "a")
    assert find_checkpoint(tmp_path / "a", fallback=True) == second


def test_a_checkpoint_of_another_format_is_refused_in_one_line(tmp_path):
    """Checkpoints are written as format 1 and only format 1 is read: another, or none, is refused in one
    line naming the checkpoint, its format and the format read, as a checkpoint folder or a run folder."""
    model, evaluation, _ = build(tmp_path, 1000)
    checkpoint = save_checkpoint(model, tmp_path / "checkpoints", [evaluation])
    manifest = json.loads((checkpoint / MANIFEST).read_text())
    assert manifest["format"] == FORMAT_VERSION == 1
    for other in (2, 0, "1", None):
        if other is None:
            del manifest["format"]
        else:
            manifest["format"] = other
        (checkpoint / MANIFEST).write_text(json.dumps(manifest))
        line = f"checkpoint {checkpoint} has format {other!r}; this version of sb3_alix reads format 1"
        for path in (checkpoint, tmp_path):
            with pytest.raises(CheckpointError) as refused:
                find_checkpoint(path)
            assert str(refused.value) == line
        with pytest.raises(CheckpointError) as refused:
            restore_checkpoint(checkpoint, TD3ALIX, training_env())
        assert str(refused.value) == line
