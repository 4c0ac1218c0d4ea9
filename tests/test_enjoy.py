"""Watching and recording trained agents (``python -m sb3_alix.runs.enjoy`` / ``sb3_alix.runs.record_video``) and the
DMC envs' logging and renderer lifetime."""

from __future__ import annotations

import gc
import logging
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch

import sb3_alix  # noqa: F401  (env ids)
from sb3_alix import enjoy, record_video
from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.envs.dmc import SETTOTALMASS_WARNING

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


def unsaved_model(path: Path, algo: str, env_id: str | None = None) -> Path:
    """An untrained model of ``algo`` on ``env_id`` (default: a fixture env of its family) saved at ``path``."""
    if env_id is not None:
        env = gym.make(env_id)
    elif issubclass(ALGORITHMS[algo], DQNALIX):
        env = gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4)  # DQNALIX stacks 4 frames
    else:
        env = gym.make("pixel-reach")
    ALGORITHMS[algo]("CnnPolicy", env, seed=0, **TINY).save(path)
    env.close()
    return path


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
        (["--env", "dmc-cheetah-run", "--no-render", "-n", "0"], "^-n/--n-timesteps must be >= 1, got 0$"),
        (["--env", "dmc-cheetah-run", "--no-render", "--n-envs", "0"], "^--n-envs must be >= 1, got 0$"),
        (
            ["--env", "dmc-cheetah-run", "--no-render", "--exp-id", "-2"],
            r"^--exp-id must be -1 \(no run folder\), 0 \(the latest run\) or a run number >= 1, got -2$",
        ),
        (
            ["--env", "dmc-cheetah-run", "--no-render", "--load-best"],
            "No model found for td3_alix on dmc-cheetah-run, path: .*best_model.zip",
        ),
    ],
)
def test_enjoy_refuses_bad_input_in_one_line(argv, match, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "td3_alix" / "dmc-cheetah-run_1").mkdir(parents=True)
    with pytest.raises(enjoy.InputError, match=match):
        enjoy.main(["--algo", "td3_alix", "-f", str(tmp_path), *argv])


def test_no_hub_download_under_rl_zoo3_default_folder(tmp_path, monkeypatch, capsys):
    """rl-zoo3's enjoy answers a missing run under its default -f with a Hugging Face Hub download
    (of ``sb3/td3_alix-dmc-cheetah-run``); ours names the run to train."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(
        enjoy.InputError, match="^no run of td3_alix on dmc-cheetah-run in rl-trained-agents/"
    ):
        enjoy.main(["--algo", "td3_alix", "--env", "dmc-cheetah-run", "--no-render"])
    assert "huggingface" not in capsys.readouterr().out.lower()


def test_algo_is_checked_against_the_zip(tmp_path):
    """Every key accepts its own zip and refuses the others', naming the key that saved it."""
    zips = {algo: unsaved_model(tmp_path / f"{algo}.zip", algo) for algo in ALGORITHMS}
    for saved, path in zips.items():
        for asked in ALGORITHMS:
            if asked == saved:
                enjoy.check_saved_algorithm(str(path), asked)
                continue
            with pytest.raises(enjoy.InputError) as refused:
                enjoy.check_saved_algorithm(str(path), asked)
            cls, asked_cls = ALGORITHMS[saved], ALGORITHMS[asked]
            assert str(refused.value) == (
                f"--algo {asked}: {path} was saved by {saved} ({cls.__name__}: "
                f"{cls.policy_aliases['CnnPolicy'].__name__}, regularizer {cls.default_regularizer!r}), "
                f"not by {asked} ({asked_cls.__name__}: {asked_cls.policy_aliases['CnnPolicy'].__name__}, "
                f"regularizer {asked_cls.default_regularizer!r}); use --algo {saved}"
            )


def test_the_zip_records_its_class_whatever_the_regularizer(tmp_path):
    """A td3_noaug run with A-LIX switched on (``-params regularizer:"'alix'"``) plays as td3_noaug: the
    zip names the class that saved it; zips from before that record use the policy and regulariser."""
    env = gym.make("pixel-reach")
    path = tmp_path / "noaug_alix.zip"
    ALGORITHMS["td3_noaug"]("CnnPolicy", env, seed=0, regularizer="alix", **TINY).save(path)
    enjoy.check_saved_algorithm(str(path), "td3_noaug")
    with pytest.raises(enjoy.InputError, match="was saved by td3_noaug .*; use --algo td3_noaug"):
        enjoy.check_saved_algorithm(str(path), "td3_alix")


def test_zips_not_of_our_algorithms_are_refused_in_one_line(tmp_path):
    from stable_baselines3 import PPO

    PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64).save(tmp_path / "ppo.zip")
    with pytest.raises(enjoy.InputError) as refused:
        enjoy.check_saved_algorithm(str(tmp_path / "ppo.zip"), "td3_alix")
    assert str(refused.value) == (
        f"--algo td3_alix: {tmp_path / 'ppo.zip'} was saved by none of sb3_alix's algorithms "
        "(ActorCriticPolicy, regularizer None), not by td3_alix (TD3ALIX: TD3ALIXPolicy, regularizer 'alix')"
    )
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(enjoy.InputError, match="text.zip is not a model saved by Stable-Baselines3 "):
        enjoy.check_saved_algorithm(str(tmp_path / "text.zip"), "td3_alix")
    with zipfile.ZipFile(tmp_path / "empty.zip", "w") as archive:
        archive.writestr("other", "")
    with pytest.raises(enjoy.InputError, match="empty.zip is not a model saved by Stable-Baselines3 "):
        enjoy.check_saved_algorithm(str(tmp_path / "empty.zip"), "td3_alix")


# the command run as ``python -m``, reporting at exit whether it imported dm_control (a DMC env's module)
REPORTS_DM_CONTROL = (
    "import atexit, runpy, sys; "
    "atexit.register(lambda: print('dm_control imported:', 'dm_control' in sys.modules)); "
    "sys.argv = sys.argv[1:]; runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)"
)


@pytest.mark.parametrize(
    ("command", "algo"), [("sb3_alix.runs.enjoy", "td3_noaug"), ("sb3_alix.runs.record_video", "dqn_alix")]
)
def test_zip_of_another_algorithm_stops_before_any_env(command, algo, tmp_path):
    """A td3_alix run copied under another key: one line naming --algo, the value and the zip's
    algorithm, exit status 2, and no env built (dm_control, which a dmc-* env imports, never loaded)."""
    run = tmp_path / "logs" / algo / "dmc-cheetah-run_1"
    run.mkdir(parents=True)
    unsaved_model(run / "dmc-cheetah-run.zip", "td3_alix", "dmc-cheetah-run")  # built, never reset: no GL
    result = subprocess.run(
        [sys.executable, "-c", REPORTS_DM_CONTROL, command, "--algo", algo, "--env", "dmc-cheetah-run"]
        + ["-f", "logs", "-n", "5", "--no-render"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr
    target = ALGORITHMS[algo]
    assert result.stderr.splitlines() == [
        f"{command}: error: --algo {algo}: logs/{algo}/dmc-cheetah-run_1/dmc-cheetah-run.zip was saved by "
        f"td3_alix (TD3ALIX: TD3ALIXPolicy, regularizer 'alix'), not by {algo} ({target.__name__}: "
        f"{target.policy_aliases['CnnPolicy'].__name__}, regularizer {target.default_regularizer!r}); "
        "use --algo td3_alix"
    ]
    assert result.stdout.splitlines()[-1] == "dm_control imported: False"


def test_command_line_error_is_one_line(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "sb3_alix.runs.record_video",
            "--algo",
            "td3_alix",
            "--env",
            "dmc-cheetah-run",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "sb3_alix.runs.record_video: error: no run of td3_alix on dmc-cheetah-run in rl-trained-agents/td3_alix "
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
