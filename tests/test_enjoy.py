"""Watching and recording trained agents (``python -m sb3_alix.enjoy`` / ``sb3_alix.record_video``) and the
DMC envs' logging and renderer lifetime."""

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

import sb3_alix  # noqa: F401  (env ids)
from sb3_alix import enjoy, record_video
from sb3_alix.envs.dmc import SETTOTALMASS_WARNING
from sb3_alix.zoo import ALGORITHMS

REPO = Path(__file__).resolve().parent.parent
TINY = dict(
    buffer_size=200, learning_starts=24, batch_size=8, policy_kwargs=dict(features_dim=16, hidden_dim=32)
)
WATCHED = {"td3_alix": "dmc-cheetah-run", "dqn_alix": "atari100k-pong"}


def saved_run(log_folder: Path, algo: str, env_id: str, **overrides) -> Path:
    """A tiny trained model saved where rl-zoo3 (and train.py) put the final model: ``<f>/<algo>/<env>_1/<env>.zip``."""
    torch.manual_seed(0)
    env = gym.make(env_id)
    model = ALGORITHMS[algo]("CnnPolicy", env, seed=0, **{**TINY, **overrides})
    model.learn(32)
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
    env_id = WATCHED[algo]
    monkeypatch.chdir(tmp_path)
    run = saved_run(Path("logs"), algo, env_id)
    steps = 20  # MoviePy writes int(n_frames / fps * fps) frames: 13 frames at 50 fps would lose one
    record_video.main(["--algo", algo, "--env", env_id, "-f", "logs", "-n", str(steps)])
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
    enjoy.main(["--algo", algo, "--env", env_id, "-f", "logs", "-n", "5", "--no-render"])
    assert f"Loading logs/{algo}/{env_id}_1/{env_id}.zip" in capsys.readouterr().out


def test_models_load_with_the_smallest_replay_buffer(tmp_path):
    """A model saved with a replay buffer too large for this machine (here 10^12 transitions) loads for
    watching, with the same policy; loading it for training fails before allocating anything."""
    env = gym.make("pixel-reach")
    model = ALGORITHMS["td3_alix"]("CnnPolicy", env, seed=0, **TINY)
    model.buffer_size = 10**12
    model.save(tmp_path / "model.zip")
    with pytest.raises(MemoryError):
        ALGORITHMS["td3_alix"].load(tmp_path / "model.zip")
    watched = enjoy.InferenceLoader(ALGORITHMS["td3_alix"]).load(str(tmp_path / "model.zip"), seed=0)
    assert watched.replay_buffer.buffer_size == model.obs_frame_stack + 1
    saved, loaded = model.policy.state_dict(), watched.policy.state_dict()
    assert saved.keys() == loaded.keys() and all(torch.equal(saved[k], loaded[k]) for k in saved)
    obs, _ = env.reset(seed=1)
    assert np.array_equal(
        model.predict(obs, deterministic=True)[0], watched.predict(obs, deterministic=True)[0]
    )


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (
            ["--env", "dmc-cheetah-rn", "--no-render"],
            "unknown environment id 'dmc-cheetah-rn'; closest valid ids: ",
        ),
        (["--env", "dmc-walker-run", "--no-render"], "no run of td3_alix on dmc-walker-run in "),
        (
            ["--env", "dmc-cheetah-run", "--no-render", "--exp-id", "3"],
            "dmc-cheetah-run_3 folder was not found",
        ),
        (["--env", "dmc-cheetah-run"], "no display to show the agent on"),
    ],
)
def test_enjoy_refuses_bad_input_in_one_line(argv, match, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "td3_alix" / "dmc-cheetah-run_1").mkdir(parents=True)
    with pytest.raises(ValueError, match=match):
        enjoy.main(["--algo", "td3_alix", "-f", str(tmp_path), *argv])


def test_command_line_error_is_one_line(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sb3_alix.record_video", "--algo", "td3_alix", "--env", "dmc-cheetah-run"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "sb3_alix.record_video: error: no run of td3_alix on dmc-cheetah-run in rl-trained-agents/td3_alix "
        "(-f/--folder: the log folder given to train.py; train one with: python train.py --algo td3_alix "
        "--env dmc-cheetah-run -f rl-trained-agents)"
    ]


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
