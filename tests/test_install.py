"""A non-editable install trains: the wheel holds the configs and the training module, and
``python -m sb3_alix.runs.train`` and ``sb3-alix-train`` run from an empty folder outside the checkout
(about 20 s in all on a 2-core CPU)."""

from __future__ import annotations

from pathlib import Path

from helpers import PARAMS_TINY, TRAIN_TINY, run_checked

from sb3_alix.algorithms import ALGORITHMS

# the ``installed`` fixture (tests/conftest.py): the wheel in a fresh venv, built once per suite run


def test_the_wheel_holds_the_configs_and_is_the_one_imported(installed):
    venv, env = installed
    code = "import sb3_alix, sb3_alix.runs.zoo as z; print(sb3_alix.__file__); print(sorted(p.name for p in z.CONFIG_DIR.iterdir()))"
    out = run_checked([str(venv / "bin" / "python"), "-c", code], venv, env).stdout.splitlines()
    assert Path(out[0]).resolve().is_relative_to(venv.resolve()), out[0]
    assert out[1] == str(sorted(["dmc.yml", "atari100k.yml", *(f"{key}.yml" for key in ALGORITHMS)]))


def test_console_script_help(installed):
    venv, env = installed
    out = run_checked([str(venv / "bin" / "sb3-alix-train"), "--help"], venv, env).stdout
    assert "--algo" in out and "--resume" in out and "--checkpoint-freq" in out


def test_module_trains_from_an_empty_folder(installed, tmp_path):
    venv, env = installed
    budget = [item for pair in TRAIN_TINY.items() for item in pair]
    params = ["-params", *(f"{k}:{v}" for k, v in PARAMS_TINY.items()), "policy_kwargs:dict(hidden_dim=32)"]
    cmd = [
        str(venv / "bin" / "python"),
        "-m",
        "sb3_alix.runs.train",
        "--algo",
        "td3_alix",
        "--env",
        "pixel-reach",
    ]
    run_checked(
        [*cmd, *budget, *params, "--seed", "0", "--no-progress"], tmp_path, env | {"MUJOCO_GL": "egl"}
    )
    assert (tmp_path / "logs" / "td3_alix" / "pixel-reach_1" / "pixel-reach.zip").is_file()
    assert list((tmp_path / "logs" / "tensorboard" / "pixel-reach").rglob("events.out.tfevents*"))
