"""train.py: the configs pass its checks, and real short runs (logs, closing summary)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import TRAIN_SHORT

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.envs.registration import ATARI100K_TASKS, EASY_TASKS, PAPER_HARD_TASKS, PAPER_MEDIUM_TASKS
from sb3_alix.runs.validation import check_hyperparameters
from sb3_alix.runs.zoo import config_for, default_config

ROOT = Path(__file__).resolve().parent.parent


TASKS = {key: PAPER_MEDIUM_TASKS + PAPER_HARD_TASKS + EASY_TASKS for key in ALGORITHMS}
TASKS |= {"dqn_alix": ATARI100K_TASKS, "der": ATARI100K_TASKS}


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_config_covers_every_task_with_valid_keys(algo):
    table = yaml.safe_load(default_config(algo).read_text())
    for env_id in TASKS[algo]:
        assert env_id in table, f"{algo}.yml lacks {env_id}"
        check_hyperparameters(ALGORITHMS[algo], config_for(default_config(algo), env_id), {"": env_id})


def test_per_task_overrides():
    def cfg(env):
        return check_hyperparameters(ALGORITHMS["td3_alix"], config_for(default_config("td3_alix"), env))[0]

    assert cfg("dmc-quadruped-run")["buffer_size"] == 100_000
    assert (cfg("dmc-walker-run")["n_steps"], cfg("dmc-walker-run")["batch_size"]) == (1, 512)
    hard = cfg("dmc-humanoid-run")
    assert hard["learning_rate"] == 8e-5 and hard["policy_kwargs"]["features_dim"] == 100
    assert hard["n_timesteps"] == 15_000_000 and hard["std_schedule"] == "linear(1.0,0.1,2000000)"
    assert cfg("dmc-cheetah-run")["n_timesteps"] == 1_500_000  # 3M frames


def test_short_real_run_writes_logs(tmp_path):
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        "--algo", "td3_alix",
        "--env", "pixel-reach",
        *TRAIN_SHORT,
        "-f", str(tmp_path),
        "--seed", "0",
        "--no-progress",
    ]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    run_dir = tmp_path / "td3_alix" / "pixel-reach_1"
    evaluations = np.load(run_dir / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [150, 300]
    assert (run_dir / "pixel-reach.zip").is_file()
    events = list((tmp_path / "tensorboard" / "pixel-reach").rglob("events.out.tfevents*"))
    assert events, "no TensorBoard event file"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = EventAccumulator(str(events[0].parent)).Reload().Tags()["scalars"]
    assert {"alix/S", "alix/nd", "train/critic_loss", "eval/mean_reward"} <= set(tags)
    assert "TensorBoard:" in result.stdout and str(tmp_path / "tensorboard" / "pixel-reach") in result.stdout
    summary = result.stdout[result.stdout.rindex("Run folder:") :]
    assert "evaluations.npz" in summary and "alix/S (shift radius, px)" in summary


def test_summary_names_only_what_the_run_has(tmp_path):
    """No evaluations (--eval-freq -1) and no adaptive S (td3_noaug): the summary mentions neither."""
    cmd = [
        sys.executable, str(ROOT / "train.py"), "--algo", "td3_noaug", "--env", "pixel-reach", "-n", "120",
        "-params", "learning_starts:60", "batch_size:8", "buffer_size:200", "policy_kwargs:dict(hidden_dim=32)",
        "-f", str(tmp_path), "--eval-freq", "-1", "--seed", "0", "--no-progress", "--log-interval", "1",
    ]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    summary = result.stdout[result.stdout.rindex("Run folder:") :]
    assert not (tmp_path / "td3_noaug" / "pixel-reach_1" / "evaluations.npz").exists()
    assert "evaluations.npz" not in summary and "alix/S" not in summary and "eval/" not in summary
    assert "pixel-reach.zip" in summary and "train/*" in summary
