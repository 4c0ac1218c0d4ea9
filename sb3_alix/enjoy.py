"""Watch a trained agent: rl-zoo3's ``enjoy`` for this package's algorithm keys and env ids.

    python -m sb3_alix.enjoy --algo td3_alix --env dmc-cheetah-run -f logs [--exp-id N] [-n STEPS]
        [--load-best | --load-checkpoint STEPS | --load-last-checkpoint] [--no-render] [--stochastic] ...

Every option of ``python -m rl_zoo3.enjoy`` works (``--help`` lists them); this runs rl-zoo3's own
script, with these differences:

* our algorithm keys are known (rl-zoo3 alone rejects them);
* a model is loaded with the smallest replay buffer its class accepts: acting needs none, and the
  training one may not fit in memory (1M DMC transitions: ~21 GB). rl-zoo3 does the same, with
  ``buffer_size=1``, for its own off-policy algorithms only;
* the frames shown are the env's ``rgb_array`` renders, displayed through OpenCV (the DMC and fixture
  envs have no window of their own);
* ``atari100k-*`` games are played whole with raw rewards (:data:`sb3_alix.envs.atari.EVAL_KWARGS`),
  so the printed episode reward is the game's score;
* bad inputs (unknown env id, no such run or model) stop with one line instead of a traceback.

``--load-checkpoint N`` loads rl-zoo3's ``rl_model_N_steps.zip`` (written with ``--save-freq``).
On a machine with no display pass ``--no-render`` (episode rewards are still printed), or record a
video with ``python -m sb3_alix.record_video`` (same arguments).
"""

from __future__ import annotations

import os
import runpy
import sys
import zipfile
from typing import Any
from unittest import mock

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import json_to_data

import sb3_alix  # noqa: F401  (MUJOCO_GL default, env ids)
from sb3_alix.envs.atari import EVAL_KWARGS
from sb3_alix.envs.registration import ATARI100K_TASKS, check_env_id
from sb3_alix.zoo import ALGORITHMS, register_with_rl_zoo


class InferenceLoader:
    """Stands for an algorithm class in rl-zoo3's ``ALGOS`` while a model is watched: ``load`` gives
    the model the smallest replay buffer its buffer class accepts (more slots per env than frames per
    observation for ours, one for SB3's)."""

    def __init__(self, algo_cls: type[BaseAlgorithm]) -> None:
        self.algo_cls = algo_cls

    def load(self, path: str, env: Any = None, **kwargs: Any) -> BaseAlgorithm:
        with zipfile.ZipFile(path) as archive:
            data = json_to_data(archive.read("data").decode(), custom_objects=kwargs.get("custom_objects"))
        n_envs = data["n_envs"] if env is None else env.num_envs
        frame_stack = data.get("replay_buffer_kwargs", {}).get("frame_stack", 0)
        return self.algo_cls.load(path, env=env, **{"buffer_size": n_envs * (frame_stack + 1), **kwargs})


def run_zoo_script(module: str, argv: list[str], prog: str) -> None:
    """Run rl-zoo3's script ``module`` (``rl_zoo3.enjoy`` or ``rl_zoo3.record_video``) as ``python -m``
    would, with ``argv`` as its arguments (``prog`` names the command in its usage and errors) and the
    differences listed in this module's docstring."""
    register_with_rl_zoo()
    import rl_zoo3
    from rl_zoo3 import utils

    create_test_env, get_model_path = utils.create_test_env, utils.get_model_path

    def model_path(exp_id: int, folder: str, algo: str, env_name: Any, *args: Any) -> tuple[str, str, str]:
        check_env_id(env_name.gym_id)
        if exp_id == 0 and utils.get_latest_run_id(os.path.join(folder, algo), env_name) == 0:
            raise ValueError(
                f"no run of {algo} on {env_name} in {os.path.join(folder, algo)} (-f/--folder: the log folder "
                f"given to train.py; train one with: python train.py --algo {algo} --env {env_name} -f {folder})"
            )
        try:
            return get_model_path(exp_id, folder, algo, env_name, *args)
        except AssertionError as error:  # rl-zoo3 asserts that the run folder exists
            raise ValueError(f"{error} (--exp-id {exp_id}, -f {folder})") from None

    def test_env(
        env_id: str, *args: Any, should_render: bool = True, env_kwargs: dict | None = None, **kwargs
    ):
        env_kwargs = dict(env_kwargs or {})
        if should_render:
            env_kwargs.setdefault("render_mode", "rgb_array")
        if env_id in ATARI100K_TASKS:
            env_kwargs = {**EVAL_KWARGS, **env_kwargs}
        return create_test_env(env_id, *args, should_render=should_render, env_kwargs=env_kwargs, **kwargs)

    loaders = {key: InferenceLoader(cls) for key, cls in ALGORITHMS.items()}
    with (
        mock.patch.dict(utils.ALGOS, loaders),
        mock.patch.object(utils, "get_model_path", model_path),
        mock.patch.object(utils, "create_test_env", test_env),
        mock.patch.object(rl_zoo3, "create_test_env", test_env),  # rl_zoo3.enjoy imports it from here
        mock.patch.object(sys, "argv", [prog, *argv]),
    ):
        runpy.run_module(module, run_name="__main__", alter_sys=False)


def has_display() -> bool:
    """Whether frames can be shown in a window (on Linux: an X11 or Wayland display is set)."""
    return not sys.platform.startswith("linux") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    wants_window = not {"--no-render", "-h", "--help"} & set(argv)
    if wants_window and not has_display():
        raise ValueError(
            "no display to show the agent on (DISPLAY is unset): pass --no-render, or record a video with "
            "python -m sb3_alix.record_video and the same arguments"
        )
    run_zoo_script("rl_zoo3.enjoy", argv, "sb3_alix.enjoy")


if __name__ == "__main__":
    try:
        main()
    except ValueError as error:
        sys.exit(f"sb3_alix.enjoy: error: {error}")
