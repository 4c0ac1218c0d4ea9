"""Resuming after a crash: a resumed run equals the uninterrupted one bit for bit, a SIGKILLed train.py
resumes from its last checkpoint to the same total, damaged checkpoints are named and skipped on request."""

import json
import os
import pickle
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from equality import assert_equal
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.envs.snapshots import env_snapshot, restore_env
from sb3_alix.layout import checkpoint_step, list_checkpoints
from sb3_alix.runs.checkpoints import (
    CheckpointError,
    ResumableCheckpointCallback,
    find_checkpoint,
    restore_checkpoint,
    save_checkpoint,
    validate,
)
from sb3_alix.td3_alix import TD3ALIX

ROOT = Path(__file__).resolve().parent.parent
AGENTS = {  # class, env id, env kwargs, hyperparameters
    "td3_alix": (TD3ALIX, "pixel-reach", {}, dict(policy_kwargs=dict(hidden_dim=32))),
    "dqn_alix": (DQNALIX, "pixel-reach-discrete", dict(grayscale=True, frame_stack=4), dict(train_freq=2)),
}


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def training_env(agent: str):
    _, env_id, env_kwargs, _ = AGENTS[agent]
    return make_vec_env(env_id, n_envs=1, seed=0, env_kwargs=env_kwargs)


def build(agent: str, folder: Path, save_freq: int = 120):
    """A fresh model with an evaluation callback and checkpoints every ``save_freq`` steps."""
    cls, _, _, kwargs = AGENTS[agent]
    model = cls(
        "CnnPolicy",
        training_env(agent),
        seed=0,
        buffer_size=1000,
        learning_starts=100,
        batch_size=8,
        **kwargs,
    )
    return model, *run_callbacks(agent, folder, save_freq)


def run_callbacks(agent: str, folder: Path, save_freq: int = 120):
    """The evaluation callback and the checkpoints every ``save_freq`` steps, of a new or resumed run."""
    _, env_id, env_kwargs, _ = AGENTS[agent]
    evaluation = EvalCallback(
        make_vec_env(env_id, n_envs=1, seed=1, env_kwargs=env_kwargs),
        eval_freq=150,
        n_eval_episodes=2,
        log_path=str(folder),
        verbose=0,
    )
    checkpoints = ResumableCheckpointCallback(save_freq, folder, keep=5, callbacks=[evaluation], verbose=0)
    return evaluation, checkpoints


def state_of(model) -> dict:
    return {
        "policy": model.policy.state_dict(),
        "optimizers": (
            [model.actor.optimizer.state_dict(), model.critic.optimizer.state_dict()]
            if isinstance(model, TD3ALIX)
            else [model.policy.optimizer.state_dict()]
        ),
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "buffer": {k: v for k, v in vars(model.replay_buffer).items() if isinstance(v, np.ndarray)},
    }


@pytest.mark.parametrize("agent", list(AGENTS))
def test_resumed_run_is_bitwise_equal_to_the_uninterrupted_one(agent, tmp_path):
    total = 400
    model, evaluation, checkpoints = build(agent, tmp_path / "a")
    model.learn(total, callback=[evaluation, checkpoints])
    saved = list_checkpoints(tmp_path / "a")
    assert [checkpoint_step(p) for p in saved] == [120, 240, 360]

    evaluation2, checkpoints2 = run_callbacks(agent, tmp_path / "b")
    resumed, _ = restore_checkpoint(saved[1], AGENTS[agent][0], training_env(agent), [evaluation2])
    assert resumed.num_timesteps == 240
    resumed.learn(
        total - resumed.num_timesteps, callback=[evaluation2, checkpoints2], reset_num_timesteps=False
    )

    assert_equal(state_of(model), state_of(resumed))
    if agent == "td3_alix":
        assert model.encoder.adaptive_shift.S.item() == resumed.encoder.adaptive_shift.S.item()
    assert evaluation.evaluations_timesteps == evaluation2.evaluations_timesteps == [150, 300]
    assert np.array_equal(evaluation.evaluations_results, evaluation2.evaluations_results)


def test_resumed_before_learning_starts_draws_the_same_random_actions(tmp_path):
    """SB3's ``load`` seeds the action space again; the checkpoint's RNG state is put back after it."""
    model, _, _ = build("td3_alix", tmp_path)
    model.learn(80, callback=ResumableCheckpointCallback(40, tmp_path, verbose=0))
    resumed, _ = restore_checkpoint(list_checkpoints(tmp_path)[0], TD3ALIX, training_env("td3_alix"))
    assert resumed.num_timesteps == 40 < resumed.learning_starts
    resumed.learn(40, reset_num_timesteps=False)
    assert np.array_equal(model.replay_buffer.actions[:80], resumed.replay_buffer.actions[:80])


@pytest.mark.parametrize(
    "env_id,env_kwargs,steps",
    [
        ("pixel-reach", {}, 300),
        ("dmc-cheetah-run", dict(fast_render=True), 40),
        ("atari100k-breakout", dict(repeat_action_probability=0.25, terminal_on_life_loss=True), 300),
    ],
)
def test_env_snapshot_continues_the_same_episodes(env_id, env_kwargs, steps):
    """Restored into a differently seeded env, the snapshot replays the same frames, rewards and resets."""
    env = make_vec_env(env_id, n_envs=1, seed=0, env_kwargs=env_kwargs)
    env.reset()
    for _ in range(30):
        env.step(np.array([env.action_space.sample()]))
    snapshot = pickle.loads(pickle.dumps(env_snapshot(env)))
    actions = [np.array([env.action_space.sample()]) for _ in range(steps)]
    expected = [env.step(action)[:3] for action in actions]
    other = make_vec_env(env_id, n_envs=1, seed=7, env_kwargs=env_kwargs)
    other.reset()
    restore_env(other, snapshot)
    for action, (obs, reward, done) in zip(actions, expected, strict=True):
        obs2, reward2, done2, _ = other.step(action)
        assert np.array_equal(obs, obs2) and reward == reward2 and done == done2


class UnknownWrapper(gym.Wrapper):
    """A wrapper :mod:`sb3_alix.envs.snapshots` knows nothing about."""


def test_env_without_snapshot_restarts_its_episode_truncated(tmp_path):
    """An unknown wrapper: the resumed run resets the env; the buffer ends the cut episode truncated."""
    env = make_vec_env("pixel-reach", n_envs=1, seed=0, wrapper_class=UnknownWrapper)
    model = TD3ALIX("CnnPolicy", env, learning_starts=50, batch_size=8, buffer_size=1000, seed=0)
    model.learn(130, callback=ResumableCheckpointCallback(120, tmp_path, verbose=0))
    checkpoint = find_checkpoint(tmp_path)
    assert json.loads((checkpoint / "manifest.json").read_text())["env_restored_exactly"] is False
    env2 = make_vec_env("pixel-reach", n_envs=1, seed=0, wrapper_class=UnknownWrapper)
    resumed, _ = restore_checkpoint(checkpoint, TD3ALIX, env2)
    resumed.learn(140 - resumed.num_timesteps, reset_num_timesteps=False)
    buffer = resumed.replay_buffer
    assert buffer.timeouts[119, 0] and not buffer.dones[119, 0]  # step 120 was mid-episode (50-step episodes)
    assert buffer.pos == 140


def test_checkpoints_are_pruned_and_partial_ones_ignored(tmp_path):
    model, evaluation, _ = build("td3_alix", tmp_path)
    model.learn(120)
    for _ in range(3):
        model.num_timesteps += 10
        save_checkpoint(model, tmp_path, [evaluation], keep=2)
    (tmp_path / ".step_0000000999.partial-1").mkdir()  # a crash mid-write leaves this
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step_0000000140", "step_0000000150"]
    assert find_checkpoint(tmp_path).name == "step_0000000150"


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    else:
        flipped = bytearray(data)
        flipped[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(flipped))


@pytest.mark.parametrize("how", ["truncated", "flipped"])
def test_damaged_checkpoint_is_named_and_fallback_takes_the_previous(how, tmp_path):
    model, evaluation, checkpoints = build("td3_alix", tmp_path, save_freq=100)
    model.learn(320, callback=[evaluation, checkpoints])
    newest = list_checkpoints(tmp_path)[-1]
    _damage(newest / "replay_buffer.pkl", how)
    with pytest.raises(CheckpointError, match=f"{newest / 'replay_buffer.pkl'}.*(truncated|corrupted)"):
        find_checkpoint(tmp_path)
    assert find_checkpoint(tmp_path, fallback=True) == list_checkpoints(tmp_path)[-2]
    with pytest.raises(CheckpointError, match="manifest.json"):
        _damage(newest / "manifest.json", "truncated")
        validate(newest)


def test_restore_refuses_another_algorithm(tmp_path):
    model, evaluation, checkpoints = build("td3_alix", tmp_path, save_freq=100)
    model.learn(150, callback=[checkpoints])
    with pytest.raises(CheckpointError, match="of TD3ALIX, not DQNALIX"):
        restore_checkpoint(list_checkpoints(tmp_path)[-1], DQNALIX, training_env("dqn_alix"))


# ------------------------------------------------------------------ train.py, killed and resumed
TRAIN = [
    sys.executable, str(ROOT / "train.py"),
    "--algo", "td3_alix", "--env", "pixel-reach", "-n", "600", "--seed", "0",
    "-params", "learning_starts:100", "batch_size:8", "buffer_size:1000", "policy_kwargs:dict(hidden_dim=32)",
    "--eval-freq", "150", "--eval-episodes", "1", "--no-progress",
    "--checkpoint-freq", "100", "--keep-checkpoints", "2",
]  # fmt: skip


# one thread: tiny convs on a loaded 2-core machine run many times slower with more
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    """train.py SIGKILLed at a random moment after its second checkpoint."""
    folder = tmp_path_factory.mktemp("killed")
    process = subprocess.Popen(
        [*TRAIN, "-f", "logs"], cwd=folder, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    run_dir = folder / "logs" / "td3_alix" / "pixel-reach_1"
    deadline = time.time() + 300
    while len(list_checkpoints(run_dir / "checkpoints")) < 2:
        assert process.poll() is None, process.stderr.read().decode()[-2000:]
        assert time.time() < deadline, "no checkpoints after 300 s"
        time.sleep(0.05)
    time.sleep(random.Random(os.getpid()).uniform(0.0, 1.0))
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (run_dir / "pixel-reach.zip").exists(), "the run finished before it was killed"
    return folder, run_dir


def test_killed_run_left_only_whole_checkpoints(killed_run):
    _, run_dir = killed_run
    for checkpoint in list_checkpoints(run_dir / "checkpoints"):
        validate(checkpoint)  # every visible checkpoint is complete; a half-written one stays hidden


def test_restored_state_equals_the_last_checkpoint(killed_run):
    _, run_dir = killed_run
    checkpoint = find_checkpoint(run_dir)
    step = json.loads((checkpoint / "manifest.json").read_text())["num_timesteps"]
    model, _ = restore_checkpoint(checkpoint, TD3ALIX, make_vec_env("pixel-reach", n_envs=1, seed=5))
    assert model.num_timesteps == step
    _, params, _ = load_from_zip_file(checkpoint / "model.zip")
    assert_equal(params["policy"], model.policy.state_dict())
    assert_equal(params["actor.optimizer"], model.actor.optimizer.state_dict())
    assert_equal(params["critic.optimizer"], model.critic.optimizer.state_dict())
    assert params["policy"]["encoder.adaptive_shift.S"].item() == model.encoder.adaptive_shift.S.item()
    with open(checkpoint / "replay_buffer.pkl", "rb") as file:
        buffer = pickle.load(file)
    assert buffer.pos == model.replay_buffer.pos == step
    assert np.array_equal(buffer.frames, model.replay_buffer.frames)
    assert np.array_equal(buffer.actions, model.replay_buffer.actions)


def test_resume_continues_to_the_same_total(killed_run):
    folder, run_dir = killed_run
    checkpoint = find_checkpoint(run_dir)
    step = checkpoint_step(checkpoint)
    result = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--resume", str(run_dir), "--no-progress"],
        cwd=folder,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"Resumed from {checkpoint.resolve()} at step {step} of 600" in result.stdout
    data, _, _ = load_from_zip_file(run_dir / "pixel-reach.zip")
    assert data["num_timesteps"] == 600
    assert list(np.load(run_dir / "evaluations.npz")["timesteps"]) == [150, 300, 450, 600]
    episodes = (run_dir / "0.monitor.csv").read_text().strip().splitlines()[2:]
    assert len(episodes) == 600 // 50, "Monitor rows lost or duplicated"


def test_resume_names_a_damaged_checkpoint_and_falls_back_on_request(tmp_path):
    run = subprocess.run([*TRAIN[:TRAIN.index("-n") + 1], "250", *TRAIN[TRAIN.index("-n") + 2:], "-f", "logs"],
                         cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    run_dir = tmp_path / "logs" / "td3_alix" / "pixel-reach_1"
    newest = list_checkpoints(run_dir / "checkpoints")[-1]
    _damage(newest / "model.zip", "truncated")
    # the run finished: --force resumes it all the same
    resume = [sys.executable, str(ROOT / "train.py"), "--resume", str(run_dir), "--force", "--no-progress"]
    failed = subprocess.run(resume, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600)
    assert failed.returncode != 0
    assert f"checkpoint file {newest / 'model.zip'} is truncated" in failed.stderr
    assert "--resume-fallback" in failed.stderr
    resumed = subprocess.run(
        [*resume, "--resume-fallback"], cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "skipping a bad checkpoint" in resumed.stdout and "at step 100 of 250" in resumed.stdout


def test_resume_rejects_other_arguments(tmp_path):
    spec_argv = ["--resume", str(tmp_path), "--algo", "der"]
    result = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *spec_argv], capture_output=True, text=True
    )
    assert result.returncode != 0 and "drop --algo" in result.stderr
