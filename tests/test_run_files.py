"""A run's files: model files are written atomically (a full disk leaves the previous file), runs started at
once get their own run and TensorBoard folders, ``--resume`` refuses a finished run (unless ``--force``)
and names a missing path."""

from __future__ import annotations

import errno
import json
import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from managers import manager_of
from refusals import refusal_of
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.layout import list_checkpoints
from sb3_alix.runs.experiment import ResumableExperimentManager
from sb3_alix.td3_alix import TD3ALIX

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
TINY = [
    "--algo", "td3_alix", "--env", "pixel-reach", "--seed", "0", "--no-progress",
    "-params", "learning_starts:60", "batch_size:8", "buffer_size:200", "policy_kwargs:dict(hidden_dim=32)",
]  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def small(cls):
    if cls is TD3ALIX:
        env, kwargs = gym.make("pixel-reach"), dict(policy_kwargs=dict(hidden_dim=16))
    else:
        env, kwargs = gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4), {}
    return cls("CnnPolicy", env, buffer_size=100, learning_starts=1000, batch_size=4, seed=0, **kwargs)


def full_disk(obj, file, *args, **kwargs) -> None:
    """torch.save / pickle.dump on a disk that fills up part-way through."""
    file.write(b"\0" * 4096)
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def perturb(model) -> None:
    with th.no_grad():
        for parameter in model.policy.parameters():
            parameter.add_(1.0)


@pytest.mark.parametrize("cls", [TD3ALIX, DQNALIX])
def test_save_on_a_full_disk_leaves_the_previous_model(cls, tmp_path, monkeypatch):
    model = small(cls)
    model.save(tmp_path / "model")  # SB3's naming: .zip appended
    before = (tmp_path / "model.zip").read_bytes()
    perturb(model)
    monkeypatch.setattr(th, "save", full_disk)
    with pytest.raises(OSError, match="No space left"):
        model.save(tmp_path / "model")
    assert (tmp_path / "model.zip").read_bytes() == before
    assert os.listdir(tmp_path) == ["model.zip"], "a temporary file was left"
    monkeypatch.undo()
    model.save(str(tmp_path / "model.zip"))
    _, params, _ = load_from_zip_file(tmp_path / "model.zip")
    assert all(th.equal(v, model.policy.state_dict()[k]) for k, v in params["policy"].items())


def test_replay_buffer_save_on_a_full_disk_leaves_the_previous_one(tmp_path, monkeypatch):
    model = small(TD3ALIX)
    model.learn(10)
    model.save_replay_buffer(tmp_path / "replay_buffer")  # .pkl appended
    before = (tmp_path / "replay_buffer.pkl").read_bytes()
    model.learn(10, reset_num_timesteps=False)
    monkeypatch.setattr(pickle, "dump", full_disk)
    with pytest.raises(OSError, match="No space left"):
        model.save_replay_buffer(tmp_path / "replay_buffer.pkl")
    assert (tmp_path / "replay_buffer.pkl").read_bytes() == before
    assert os.listdir(tmp_path) == ["replay_buffer.pkl"]


def test_best_model_of_an_evaluation_on_a_full_disk_is_the_previous_one(tmp_path, monkeypatch):
    """EvalCallback's ``best_model.zip`` (what ``enjoy --load-best`` reads) stays whole."""
    model = small(TD3ALIX)
    evaluation = EvalCallback(
        make_vec_env("pixel-reach", n_envs=1, seed=1),
        eval_freq=10,
        n_eval_episodes=1,
        best_model_save_path=str(tmp_path),
        verbose=0,
    )
    model.learn(10, callback=evaluation)
    before = (tmp_path / "best_model.zip").read_bytes()
    evaluation.best_mean_reward = -np.inf  # the next evaluation is a new best
    perturb(model)
    monkeypatch.setattr(th, "save", full_disk)
    with pytest.raises(OSError, match="No space left"):
        model.learn(10, callback=evaluation, reset_num_timesteps=False)
    assert (tmp_path / "best_model.zip").read_bytes() == before
    assert os.listdir(tmp_path) == ["best_model.zip"]


def test_runs_started_at_once_claim_their_own_folders(tmp_path):
    """Managers started together into one log folder: each claims its own run and TensorBoard folder."""
    n = 4
    plan_args = [*TINY, "-f", str(tmp_path / "logs")]
    managers = [manager_of(plan_args) for _ in range(n)]
    barrier = threading.Barrier(n)

    def claim(manager: ResumableExperimentManager) -> None:
        barrier.wait()
        manager.create_log_folder()

    threads = [threading.Thread(target=claim, args=(manager,)) for manager in managers]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    runs = sorted(Path(m.save_path).name for m in managers)
    assert runs == [f"pixel-reach_{k}" for k in range(1, n + 1)]
    boards = sorted(m.tensorboard_dir.name for m in managers)
    assert boards == [f"TD3ALIX_{k}" for k in range(1, n + 1)]
    assert all(Path(m.params_path).is_dir() and m.tensorboard_dir.is_dir() for m in managers)


@pytest.mark.slow
def test_two_train_py_processes_at_once_get_their_own_folders(tmp_path):
    cmd = [sys.executable, str(ROOT / "train.py"), *TINY, "-n", "80", "--eval-freq", "-1", "--checkpoint-freq", "0"]  # fmt: skip
    processes = [
        subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    for process in processes:
        assert process.wait(timeout=600) == 0, process.stderr.read().decode()[-2000:]
    for k in (1, 2):
        assert (tmp_path / "logs" / "td3_alix" / f"pixel-reach_{k}" / "pixel-reach.zip").is_file()
        board = tmp_path / "logs" / "tensorboard" / "pixel-reach" / f"TD3ALIX_{k}"
        assert len(list(board.glob("events.out.tfevents*"))) == 1, board


def train(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args],
        cwd=folder,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_resume_of_a_finished_run_is_refused_unless_forced(tmp_path):
    done = train(tmp_path, *TINY, "-n", "120", "--eval-freq", "-1", "--checkpoint-freq", "50")
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "logs" / "td3_alix" / "pixel-reach_1"
    final = run / "pixel-reach.zip"
    before, stamp = final.read_bytes(), final.stat().st_mtime_ns
    checkpoints = list_checkpoints(run / "checkpoints")

    refused = train(tmp_path, "--resume", str(run), "--no-progress")
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1, refused.stderr[-2000:]
    refusal = refusal_of(refused.stderr)
    assert (refusal.name, refusal.value) == ("--resume", str(run.resolve()))
    assert "unfinished run" in refusal.allowed and str(final.resolve()) in refusal.allowed
    assert "--force" in refusal.allowed
    assert final.read_bytes() == before and final.stat().st_mtime_ns == stamp
    assert list_checkpoints(run / "checkpoints") == checkpoints

    forced = train(tmp_path, "--resume", str(run), "--force", "--no-progress")
    assert forced.returncode == 0, forced.stderr[-2000:]
    assert "at step 100 of 120" in forced.stdout
    data, _, _ = load_from_zip_file(final)
    assert data["num_timesteps"] == 120 and final.stat().st_mtime_ns != stamp


def test_resume_of_a_missing_path_names_it(tmp_path):
    missing = tmp_path / "no" / "such" / "run"
    result = train(tmp_path, "--resume", str(missing))
    assert result.returncode == 2
    assert result.stderr.strip() == (
        f"train.py: error: {missing} does not exist: expected a run folder or a checkpoint folder"
    )


def test_resume_of_a_checkpoint_of_another_format_is_refused_in_one_line(tmp_path):
    checkpoint = tmp_path / "run" / "checkpoints" / "step_0000000100"
    checkpoint.mkdir(parents=True)
    (checkpoint / "manifest.json").write_text(json.dumps({"format": 2, "files": {}}))
    for path in (checkpoint, tmp_path / "run"):
        result = train(tmp_path, "--resume", str(path))
        assert result.returncode == 2 and result.stdout == ""
        assert result.stderr.strip() == (
            f"train.py: error: checkpoint {checkpoint} has format 2; this version of sb3_alix reads format 1"
        )
