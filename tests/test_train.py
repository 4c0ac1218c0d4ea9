"""train.py: rl-zoo3 integration, early errors, and a real short run."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_alix.envs.registration import ATARI100K_TASKS, EASY_TASKS, PAPER_HARD_TASKS, PAPER_MEDIUM_TASKS
from sb3_alix.zoo import ALGORITHMS, check_hyperparameters, config_for, default_config

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("train_cli", ROOT / "train.py")
train_cli = importlib.util.module_from_spec(spec)
spec.loader.exec_module(train_cli)


TASKS = {key: PAPER_MEDIUM_TASKS + PAPER_HARD_TASKS + EASY_TASKS for key in ALGORITHMS}
TASKS |= {"dqn_alix": ATARI100K_TASKS, "der": ATARI100K_TASKS}


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_every_config_covers_every_task_with_valid_keys(algo):
    table = yaml.safe_load(default_config(algo).read_text())
    for env_id in TASKS[algo]:
        assert env_id in table, f"{algo}.yml lacks {env_id}"
        check_hyperparameters(ALGORITHMS[algo], config_for(default_config(algo), env_id))


def test_per_task_overrides():
    cfg = lambda env: config_for(default_config("td3_alix"), env)  # noqa: E731
    assert cfg("dmc-quadruped-run")["buffer_size"] == 100_000
    assert (cfg("dmc-walker-run")["n_steps"], cfg("dmc-walker-run")["batch_size"]) == (1, 512)
    hard = cfg("dmc-humanoid-run")
    assert hard["learning_rate"] == 8e-5 and "features_dim=100" in hard["policy_kwargs"]
    assert hard["n_timesteps"] == 15_000_000 and hard["std_schedule"] == "linear(1.0,0.1,2000000)"
    assert cfg("dmc-cheetah-run")["n_timesteps"] == 1_500_000  # 3M frames


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--algo", "td3_alx"], "unknown algorithm 'td3_alx'.*td3_alix"),
        (["--env", "dmc-cheetah-runn"], "closest valid ids: dmc-cheetah-run"),
        (["-params", "batchsize:64"], "unknown hyperparameter 'batchsize'.*batch_size"),
        (["-params", "std_schedule:'linear(1,2)'"], "schedule 'linear\\(1,2\\)'"),
        (["-conf", "missing.yml"], "missing.yml does not exist"),
        (["--env", "pixel-reach-discrete"], "TD3ALIX needs a Box action space.*Discrete.*dqn_alix, der"),
        (["--algo", "der", "--env", "pixel-reach"], "DER needs a Discrete action space.*td3_alix"),
        (["--checkpoint-freq", "-5"], "--checkpoint-freq must be >= 0"),
    ],
)
def test_bad_input_fails_before_anything_is_built(argv, match):
    with pytest.raises(ValueError, match=match):
        train_cli.build_zoo_argv(argv)


def test_zoo_argv_defaults():
    argv, _ = train_cli.build_zoo_argv(["--algo", "drqv2", "--env", "dmc-walker-walk"])
    assert argv[argv.index("-conf") + 1].endswith("zoo_configs/drqv2.yml")
    assert argv[argv.index("-tb") + 1] == os.path.join("logs", "tensorboard")
    assert argv[argv.index("--eval-freq") + 1] == "5000" and "--progress" in argv


def test_help_lists_our_options_with_their_defaults_before_rl_zoo3s(capsys):
    argv, args = train_cli.build_zoo_argv(["--help"])
    assert argv == ["--help"] and (args.checkpoint_freq, args.keep_checkpoints) == (100_000, 2)
    shown = " ".join(capsys.readouterr().out.split())  # argparse wraps to the terminal's width
    for flag in ("--demo", "--no-progress", "--checkpoint-freq N", "--keep-checkpoints K", "--resume PATH"):
        assert flag in shown
    assert "(default 100000; 0: none)" in shown and "(default 2)" in shown


def test_short_real_run_writes_logs(tmp_path):
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        "--algo", "td3_alix",
        "--env", "pixel-reach",
        "-n", "300",
        "-params", "learning_starts:100", "batch_size:8", "buffer_size:1000", "policy_kwargs:dict(hidden_dim=32)",
        "-f", str(tmp_path),
        "--eval-freq", "150",
        "--eval-episodes", "1",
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
