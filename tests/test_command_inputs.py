"""Inputs of the sweep, enjoy / record_video and the report refused in one line before any work (no Ray,
no env, no output folder), the report's damaged runs and missing extra named, and record_video's frames:
each through a real process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch
from helpers import AGENT_TINY
from refusals import refusal_of

import sb3_alix  # noqa: F401  (env ids)
from sb3_alix.evaluation import report
from sb3_alix.runs import enjoy, record_video, sweep
from sb3_alix.td3_alix import TD3ALIX

ENV = os.environ | {"MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
# a command's main in a fresh interpreter, then what it did: Ray imported, envs made (gym.make, EnvSpec.make)
PROBE = """import importlib, sys
import gymnasium
from gymnasium.envs import registration
made, make = [], registration.make
gymnasium.make = registration.make = lambda *args, **kwargs: made.append(args) or make(*args, **kwargs)
status = importlib.import_module(sys.argv[1]).main(sys.argv[2:])
print("ray imported:", "ray" in sys.modules, "envs made:", len(made))
sys.exit(status)"""


def probe(module: str, argv: list[str], cwd: Path) -> tuple[int, list[str], str]:
    """``module``'s main on ``argv`` in a fresh interpreter: its exit status, stderr lines and the probe's
    line."""
    result = subprocess.run(
        [sys.executable, "-c", PROBE, module, *argv],
        cwd=cwd,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return result.returncode, result.stderr.splitlines(), result.stdout.splitlines()[-1]


def saved_run(log_folder: Path, env_id: str = "pixel-reach") -> Path:
    """An untrained td3_alix model where train.py puts the final one: ``<f>/td3_alix/<env>_1/<env>.zip``."""
    torch.manual_seed(0)
    run = log_folder / "td3_alix" / f"{env_id}_1"
    run.mkdir(parents=True)
    TD3ALIX("CnnPolicy", gym.make(env_id), seed=0, **AGENT_TINY).save(run / f"{env_id}.zip")
    return run


def test_sweep_out_naming_a_file_is_refused_before_ray_starts(tmp_path, capsys):
    file = tmp_path / "results.txt"
    file.write_text("not a folder")
    argv = ["--algos", "td3_alix", "--envs", "pixel-reach", "--seeds", "0", "--out"]
    status, (first,), probed = probe("sb3_alix.runs.sweep", [*argv, str(file)], tmp_path)
    assert status == 2 and probed == "ray imported: False envs made: 0"
    assert sweep.main([*argv, str(file / "sweep")]) == 2  # a path under a file
    for line, out in ((first, file), (capsys.readouterr().err.strip(), file / "sweep")):
        refused = refusal_of(line, sweep.PROG)
        assert (refused.name, refused.value) == ("--out", str(out))
        assert refused.allowed.startswith("a folder") and f"{file} is a file" in refused.allowed
    assert file.read_text() == "not a folder"


@pytest.mark.parametrize("module", [enjoy, record_video])
def test_env_kwargs_the_env_does_not_take_are_refused_before_any_env(module, tmp_path):
    saved_run(tmp_path / "logs")
    argv = ["--algo", "td3_alix", "--env", "pixel-reach", "-n", "2", "--no-render", "--env-kwargs", "bogus:1"]
    status, (line,), probed = probe(module.__name__, argv, tmp_path)
    assert status == 2 and probed.endswith("envs made: 0")
    refused = refusal_of(line, module.PROG)
    assert (refused.name, refused.value, refused.where) == ("env_kwargs.bogus", 1, "from --env-kwargs")
    assert refused.allowed.startswith("a parameter of PixelReachEnv") and "image_size" in refused.allowed


def test_env_kwargs_the_env_takes_run_and_unreadable_ones_are_refused(tmp_path, capsys):
    saved_run(tmp_path / "logs")
    argv = ["--algo", "td3_alix", "--env", "pixel-reach", "-n", "2", "--no-render", "--env-kwargs"]
    status, _, probed = probe(enjoy.__name__, [*argv, "image_size:32", "random_goal:False"], tmp_path)
    assert status == 0 and not probed.endswith("envs made: 0")  # the probe sees the envs rl-zoo3 makes
    assert enjoy.main([*argv, "bogus", "-f", str(tmp_path / "logs")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    refused = refusal_of(line, enjoy.PROG)
    assert (refused.name, refused.value) == ("--env-kwargs", "bogus") and "key:value" in refused.allowed


def test_record_video_refuses_fewer_than_one_step_before_any_env(tmp_path, capsys):
    run = saved_run(tmp_path / "logs")
    argv = ["--algo", "td3_alix", "--env", "pixel-reach", "-f", str(tmp_path / "logs"), "-n"]
    status, (first,), probed = probe(record_video.__name__, [*argv, "0"], tmp_path)
    assert status == 2 and probed.endswith("envs made: 0")
    assert record_video.main([*argv, "-1"]) == 2
    for line, steps in ((first, 0), (capsys.readouterr().err.strip(), -1)):
        refused = refusal_of(line, record_video.PROG)
        assert (refused.name, refused.value) == ("-n", steps) and refused.allowed.startswith("an int >= 1")
    assert not (run / "videos").exists()


def frames_of(path: Path) -> int:
    capture, count = cv2.VideoCapture(str(path)), 0
    while capture.read()[0]:
        count += 1
    capture.release()
    return count


def test_record_video_writes_the_reset_frame_and_one_per_step(tmp_path):
    """``-n 7`` at pixel-reach's 10 frames/s: 8 frames, where SB3's MoviePy clip wrote 7 (its duration,
    eight 0.1 s summed, is 0.7999...)."""
    run = saved_run(tmp_path / "logs")
    argv = [
        sys.executable,
        "-m",
        "sb3_alix.runs.record_video",
        "--algo",
        "td3_alix",
        "--env",
        "pixel-reach",
        "-n",
        "7",
    ]
    result = subprocess.run(argv, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    (video,) = (run / "videos").iterdir()
    assert video.name == "final-model-td3_alix-pixel-reach-step-0-to-step-7.mp4"
    assert frames_of(video) == 8


def report_argv(log_folder: Path) -> list[str]:
    return [
        "--log-folder",
        str(log_folder),
        "--algos",
        "td3_alix",
        "--envs",
        "pixel-reach",
        "--out",
        "report",
    ]


def test_report_names_a_damaged_evaluations_file_in_one_line(tmp_path, capsys):
    run = tmp_path / "logs" / "td3_alix" / "pixel-reach_1"
    run.mkdir(parents=True)
    npz = run / "evaluations.npz"
    np.savez(npz, timesteps=[10, 20], results=[[1.0], [2.0]], ep_lengths=[[50], [50]])
    good = npz.read_bytes()
    npz.write_bytes(good[: len(good) // 2])  # truncated
    command = [sys.executable, "-m", "sb3_alix.evaluation.report", *report_argv(tmp_path / "logs")]
    result = subprocess.run(command, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    for damaged in (b"not a zip\n", b""):
        npz.write_bytes(damaged)
        with pytest.raises(SystemExit):
            report.main([*report_argv(tmp_path / "logs")[:-1], str(tmp_path / "report")])
        lines.append(capsys.readouterr().err.strip())
    for line in lines:
        assert line.startswith(f"{report.PROG}: error: {npz}: damaged")
        assert f"leave the run out (move {run} out of --log-folder) or re-run it" in line
    assert not (tmp_path / "report").exists()


def test_report_without_the_eval_extra_says_so_in_one_line(tmp_path):
    """As from a wheel installed without extras: rliable cannot be imported."""
    code = (
        "import runpy, sys; sys.modules['rliable'] = None; sys.argv[0] = 'report'; "
        "runpy.run_module('sb3_alix.evaluation.report', run_name='__main__', alter_sys=True)"
    )
    argv = [sys.executable, "-c", code, *report_argv(tmp_path)]
    result = subprocess.run(argv, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert result.stderr.splitlines() == [
        f"{report.PROG}: error: needs the 'eval' extra (no module named 'rliable'): {report.EVAL_EXTRA}"
    ]
    assert 'pip install "sb3-alix[eval]"' in report.EVAL_EXTRA
    imported = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; sys.modules['rliable'] = None; import sb3_alix.evaluation.report",
        ],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "ModuleNotFoundError: sb3_alix.evaluation.report needs the 'eval' extra" in imported.stderr
