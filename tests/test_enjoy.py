"""Watching and recording trained agents: ``python -m sb3_alix.runs.enjoy`` / ``sb3_alix.runs.record_video``
are rl-zoo3's own commands through the seam (:func:`sb3_alix.runs.zoo.run_zoo_command`); their bad input
ends in one line and exit status 2; their windows are gymnasium's. Also the DMC envs' logging and renderer
lifetime. Loading a model to act, and the zip's class checked, are the agents' (tests/test_load.py)."""

from __future__ import annotations

import gc
import logging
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

import sb3_alix  # noqa: F401  (env ids)
from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.envs.dmc import SETTOTALMASS_WARNING
from sb3_alix.runs import enjoy, record_video
from sb3_alix.runs.zoo import zoo_help
from sb3_alix.td3_alix import TD3ALIX

WATCHED = {"td3_alix": "dmc-cheetah-run", "dqn_alix": "atari100k-pong"}


def saved_run(log_folder: Path, algo: str, env_id: str, steps: int = 32) -> Path:
    """A model trained ``steps`` steps (0: untrained) saved where rl-zoo3 (and train.py) put the final
    model: ``<f>/<algo>/<env>_1/<env>.zip``."""
    torch.manual_seed(0)
    env = gym.make(env_id)
    model = ALGORITHMS[algo]("CnnPolicy", env, seed=0, **AGENT_TINY)
    if steps:
        model.learn(steps)
    run = log_folder / algo / f"{env_id}_1"
    run.mkdir(parents=True)
    model.save(run / f"{env_id}.zip")
    env.close()
    return run


def read_video(path: Path) -> tuple[list[np.ndarray], float]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while (ok_frame := capture.read())[0]:
        frames.append(cv2.cvtColor(ok_frame[1], cv2.COLOR_BGR2RGB))
    fps = capture.get(cv2.CAP_PROP_FPS)
    capture.release()
    return frames, fps


@pytest.mark.parametrize("algo", list(WATCHED))
def test_record_video_and_enjoy_a_saved_model(algo, tmp_path, monkeypatch, capsys):
    """Under the default ``-f``: train.py's ``logs``."""
    env_id = WATCHED[algo]
    monkeypatch.chdir(tmp_path)
    run = saved_run(Path("logs"), algo, env_id)
    steps = 13  # 14 frames at 50 fps: SB3's MoviePy clip alone wrote 13 (record_video.EveryFrameRecorder)
    assert record_video.main(["--algo", algo, "--env", env_id, "-n", str(steps)]) == 0
    video = run / "videos" / f"final-model-{algo}-{env_id}-step-0-to-step-{steps}.mp4"
    assert video.is_file() and video.stat().st_size > 1000

    frames, fps = read_video(video)
    reference = gym.make(env_id, render_mode="rgb_array")
    reference.reset(seed=0)  # record_video's env: --seed 0, the reset frame comes first
    first = reference.render()
    assert len(frames) == steps + 1  # the reset frame, then one per step
    assert frames[0].shape == first.shape == ((84, 84, 3) if algo == "td3_alix" else (210, 160, 3))
    assert fps == reference.metadata["render_fps"]
    # the env's rgb_array frames (up to the mp4's lossy compression), and the agent moved the scene
    assert np.abs(frames[0].astype(float) - first).mean() < 6
    assert any(np.abs(f.astype(float) - frames[0]).mean() > 0.05 for f in frames[1:])
    reference.close()

    capsys.readouterr()
    assert enjoy.main(["--algo", algo, "--env", env_id, "-n", "5", "--no-render"]) == 0
    assert f"Loading logs/{algo}/{env_id}_1/{env_id}.zip" in capsys.readouterr().out


@pytest.mark.parametrize("env_id", ["pixel-reach", "dmc-cheetah-run"])
def test_human_mode_shows_the_frames_the_env_renders(env_id, monkeypatch):
    """enjoy's ``render_mode="human"``: ``gym.make`` puts gymnasium's HumanRendering (a pygame window)
    around our envs' ``rgb_array`` frames; its pixels read back through SDL's dummy driver."""
    import pygame

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # a window with no screen
    human, twin = gym.make(env_id, render_mode="human"), gym.make(env_id, render_mode="rgb_array")
    human.reset(seed=0)
    twin.reset(seed=0)
    for step in range(3):
        window = pygame.surfarray.array3d(pygame.display.get_surface()).swapaxes(0, 1)
        assert np.array_equal(window, twin.render()), step
        action = twin.action_space.sample()
        human.step(action)
        twin.step(action)
    human.close()
    twin.close()


def test_enjoy_renders_without_patching_rl_zoo3(tmp_path, monkeypatch, capsys):
    """Without ``--no-render``: rl-zoo3's own ``render_mode="human"`` env, at its 10 frames/s."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    saved_run(tmp_path, "td3_alix", "pixel-reach", steps=0)
    assert enjoy.main(["--algo", "td3_alix", "--env", "pixel-reach", "-f", str(tmp_path), "-n", "10"]) == 0
    assert f"Loading {tmp_path}/td3_alix/pixel-reach_1/pixel-reach.zip" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--env", "dmc-cheetah-run", "--exp-id", "3"],
            "The {f}/td3_alix/dmc-cheetah-run_3 folder was not found",
        ),
        (
            ["--env", "dmc-cheetah-run", "--load-best"],
            "No model found for td3_alix on dmc-cheetah-run, path: {f}/td3_alix/dmc-cheetah-run_1/best_model.zip",
        ),
        (
            ["--env", "dmc-walker-run"],
            "No model found for td3_alix on dmc-walker-run, path: {f}/td3_alix/dmc-walker-run.zip",
        ),
        # a model file there (at --exp-id -1: no run folder), so rl-zoo3 goes on to the env id
        (
            ["--env", "dmc-cheetah-rn", "--exp-id", "-1"],
            "unknown environment id 'dmc-cheetah-rn'; closest valid ids: dmc-cheetah-run, ",
        ),
    ],
)
def test_enjoy_refuses_bad_input_in_one_line(argv, message, tmp_path, capsys):
    (tmp_path / "td3_alix" / "dmc-cheetah-run_1").mkdir(parents=True)
    (tmp_path / "td3_alix" / "dmc-cheetah-rn.zip").write_text("")
    assert enjoy.main(["--algo", "td3_alix", "-f", str(tmp_path), *argv]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("sb3_alix.runs.enjoy: error: " + message.format(f=tmp_path))


def test_no_hub_download_without_f(tmp_path, monkeypatch, capsys):
    """rl-zoo3's enjoy answers a missing run under its default -f (``rl-trained-agents``) with a Hugging
    Face Hub download (of ``sb3/td3_alix-dmc-cheetah-run``); ours looks in train.py's ``logs``."""
    monkeypatch.chdir(tmp_path)
    assert enjoy.main(["--algo", "td3_alix", "--env", "dmc-cheetah-run", "--no-render"]) == 2
    out, err = capsys.readouterr()
    assert err == "sb3_alix.runs.enjoy: error: The logs/td3_alix folder was not found\n"
    assert "huggingface" not in out.lower()


PROBE = """import importlib, sys
status = importlib.import_module(sys.argv[1]).main(sys.argv[2:])
print("dm_control imported:", "dm_control" in sys.modules)
sys.exit(status)"""


@pytest.mark.parametrize(
    ("command", "algo"), [("sb3_alix.runs.enjoy", "td3_noaug"), ("sb3_alix.runs.record_video", "dqn_alix")]
)
def test_zip_of_another_algorithm_is_refused_in_one_line_before_any_env(command, algo, tmp_path):
    """A td3_alix run copied under another key: one line naming --algo and the key to use, exit status
    2, and no env built (a fresh interpreter that never imported dm_control)."""
    run = saved_run(tmp_path / "logs", "td3_alix", "dmc-cheetah-run", steps=0)
    (tmp_path / "logs" / algo).mkdir()
    run.rename(tmp_path / "logs" / algo / run.name)
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            PROBE,
            command,
            *f"--algo {algo} --env dmc-cheetah-run -n 5 --no-render".split(),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"{command}: error: --algo {algo}: logs/{algo}/dmc-cheetah-run_1/dmc-cheetah-run.zip was saved by "
        "TD3ALIX; use --algo td3_alix"
    ]
    assert result.stdout == "dm_control imported: False\n"


class RenamedTD3ALIX(TD3ALIX):
    """A user's subclass: no algorithm key names it."""


@pytest.mark.parametrize(
    ("load", "chosen"),
    [
        ([], "pixel-reach.zip"),
        (["--load-best"], "best_model.zip"),
        (["--load-checkpoint", "4"], "rl_model_4_steps.zip"),
        (["--load-last-checkpoint"], "rl_model_8_steps.zip"),
    ],
)
def test_the_zip_rl_zoo3_would_load_is_the_one_checked(load, chosen, tmp_path, capsys):
    """Each of rl-zoo3's model choices; a zip a class of no key saved names the class to load it with."""
    run = saved_run(tmp_path, "td3_alix", "pixel-reach", steps=0)
    for name in ("best_model.zip", "rl_model_4_steps.zip", "rl_model_8_steps.zip"):
        (run / name).write_bytes((run / "pixel-reach.zip").read_bytes())
    RenamedTD3ALIX("CnnPolicy", "pixel-reach", seed=0, **AGENT_TINY).save(run / chosen)
    argv = [
        "--algo",
        "td3_alix",
        "--env",
        "pixel-reach",
        "-f",
        str(tmp_path),
        "-n",
        "2",
        "--no-render",
        *load,
    ]
    assert enjoy.main(argv) == 2
    out, err = capsys.readouterr()
    assert err == (
        f"sb3_alix.runs.enjoy: error: --algo td3_alix: {run / chosen} was saved by RenamedTD3ALIX, which no "
        "--algo key loads: load it with RenamedTD3ALIX.load\n"
    )
    assert out == ""


@pytest.mark.parametrize("command", ["enjoy", "record_video"])
def test_the_model_options_are_rl_zoo3s(command):
    """The options check_saved_by reads are rl-zoo3's own, in each command's parser."""
    flags = {flag for action in enjoy.MODEL_OPTIONS._actions for flag in action.option_strings}
    zoo = set(zoo_help(command, "prog").replace(",", " ").split())
    assert flags <= zoo, flags - zoo


def test_console_scripts(installed):
    """``sb3-alix-enjoy`` and ``sb3-alix-record-video`` of a wheel install (tests/conftest.py) are the
    commands."""
    venv, env = installed
    for script, prog in (("sb3-alix-enjoy", enjoy.PROG), ("sb3-alix-record-video", record_video.PROG)):
        result = subprocess.run(
            [str(venv / "bin" / script), "--help"],
            cwd=venv,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, result.stderr
        assert result.stdout.startswith(f"usage: {prog} ") and "--load-best" in result.stdout


def test_settotalmass_warning_is_dropped_and_other_absl_warnings_kept(caplog):
    from absl import logging as absl_logging

    with caplog.at_level(logging.WARNING, logger="absl"):
        env = gym.make("dmc-cheetah-run")  # cheetah.xml is the suite model with <compiler settotalmass>
        absl_logging.warning("another absl warning")
        env.close()
    messages = [record.getMessage() for record in caplog.records]
    assert messages == ["another absl warning"]
    assert not any(SETTOTALMASS_WARNING in m for m in messages)


def _live_gl_contexts() -> int:
    from dm_control._render.pyopengl.egl_renderer import EGLContext

    gc.collect()
    return sum(type(o) is EGLContext and bool(o._context) for o in gc.get_objects())


@pytest.mark.skipif(os.environ.get("MUJOCO_GL", "egl") != "egl", reason="counts EGL contexts")
def test_closed_dmc_envs_free_their_renderers_then_reach_duplo_renders():
    before = _live_gl_contexts()
    for i in range(12):
        env = gym.make("dmc-cheetah-run" if i % 2 else "dmc-walker-walk", image_size=32)
        env.reset(seed=i)  # builds the camera and the GL context
        env.step(env.action_space.sample())
        env.close()
    assert _live_gl_contexts() == before
    duplo = gym.make("dmc-reach-duplo")
    obs, _ = duplo.reset(seed=0)
    obs, *_ = duplo.step(duplo.action_space.sample())
    assert obs.shape == (9, 84, 84) and obs.std() > 10  # a rendered scene, not a blank frame
    duplo.close()
    assert _live_gl_contexts() == before
