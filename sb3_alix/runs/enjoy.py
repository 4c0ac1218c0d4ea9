"""Watch a trained agent: rl-zoo3's ``enjoy`` for this package's algorithm keys and env ids.

    python -m sb3_alix.runs.enjoy --algo td3_alix --env dmc-cheetah-run -f logs [--exp-id N] [-n STEPS]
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
* the model zip's algorithm is checked against ``--algo`` before any env is built (its ``data`` records
  the policy class and the encoder's regulariser, which tell our algorithm classes apart);
* bad inputs (unknown env id, ``--algo`` not the zip's, ``-n`` or ``--n-envs`` below 1, no such run,
  model or zip) stop with one line and exit status 2 instead of a traceback (or, under rl-zoo3's
  default ``-f``, a Hugging Face Hub download).

``--load-checkpoint N`` loads rl-zoo3's ``rl_model_N_steps.zip`` (written with ``--save-freq``).
On a machine with no display pass ``--no-render`` (episode rewards are still printed), or record a
video with ``python -m sb3_alix.runs.record_video`` (same arguments).
"""

from __future__ import annotations

import argparse
import json
import os
import runpy
import sys
import zipfile
from collections.abc import Callable
from typing import Any
from unittest import mock

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import json_to_data

import sb3_alix  # noqa: F401  (MUJOCO_GL default, env ids)
from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.envs.atari import EVAL_KWARGS
from sb3_alix.envs.registration import ATARI100K_TASKS, check_env_id
from sb3_alix.runs.zoo import register_with_rl_zoo


class InputError(Exception):
    """A bad command-line input. Not a ``ValueError``: rl-zoo3's ``enjoy`` answers one raised while it
    looks for the model under its default ``-f`` (``rl-trained-agents``) with a Hugging Face Hub download."""


def saved_data(path: str, *keys: str) -> dict[str, Any]:
    """``keys`` of the ``data`` an SB3 model zip holds (the model's attributes, no weights), deserialized."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError) as error:
        raise InputError(f"{path} is not a model saved by Stable-Baselines3 ({error})") from None
    return json_to_data(json.dumps({key: data[key] for key in keys if key in data}))


def check_saved_algorithm(path: str, algo: str) -> None:
    """``--algo`` is the key of the algorithm that saved the model at ``path``: read from its zip (the
    class that saved it, :class:`~sb3_alix.saving.AtomicSave`; in zips from before that was recorded, the
    policy class and the encoder's regulariser: our classes differ in nothing else by default)."""
    data = saved_data(path, "saved_by", "policy_class", "policy_kwargs")
    policy = data.get("policy_class")
    regularizer = (data.get("policy_kwargs") or {}).get("encoder_kwargs", {}).get("regularizer")

    def saves(cls: type[BaseAlgorithm]) -> bool:
        if "saved_by" in data:
            return data["saved_by"] == cls.__name__
        base = cls.policy_aliases["CnnPolicy"]
        return (
            isinstance(policy, type) and issubclass(policy, base) and regularizer == cls.default_regularizer
        )

    def described(cls: type[BaseAlgorithm]) -> str:
        policy_name = cls.policy_aliases["CnnPolicy"].__name__
        return f"{cls.__name__}: {policy_name}, regularizer {cls.default_regularizer!r}"

    if saves(ALGORITHMS[algo]):
        return
    savers = [key for key, cls in ALGORITHMS.items() if saves(cls)]
    policy_name = getattr(policy, "__name__", policy)
    saver = (
        f"{savers[0]} ({described(ALGORITHMS[savers[0]])})"
        if savers
        else f"none of sb3_alix's algorithms ({policy_name}, regularizer {regularizer!r})"
    )
    raise InputError(
        f"--algo {algo}: {path} was saved by {saver}, not by {algo} ({described(ALGORITHMS[algo])})"
        + (f"; use --algo {savers[0]}" if savers else "")
    )


def check_options(options: argparse.Namespace) -> None:
    """The rl-zoo3 options it would take without a word (``-n 0`` plays nothing)."""
    for flag, value in (("-n/--n-timesteps", options.n_timesteps), ("--n-envs", options.n_envs)):
        if value < 1:
            raise InputError(f"{flag} must be >= 1, got {value}")
    if options.exp_id < -1:
        raise InputError(
            f"--exp-id must be -1 (no run folder), 0 (the latest run) or a run number >= 1, got {options.exp_id}"
        )


class InferenceLoader:
    """Stands for an algorithm class in rl-zoo3's ``ALGOS`` while a model is watched: ``load`` gives
    the model the smallest replay buffer its buffer class accepts (more slots per env than frames per
    observation for ours, one for SB3's)."""

    def __init__(self, algo_cls: type[BaseAlgorithm]) -> None:
        self.algo_cls = algo_cls

    def load(self, path: str, env: Any = None, **kwargs: Any) -> BaseAlgorithm:
        data = saved_data(path, "n_envs", "replay_buffer_kwargs")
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
    parse_args = argparse.ArgumentParser.parse_args

    def checked_options(parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> argparse.Namespace:
        options = parse_args(parser, *args, **kwargs)
        check_options(options)
        return options

    def model_path(exp_id: int, folder: str, algo: str, env_name: Any, *args: Any) -> tuple[str, str, str]:
        try:
            check_env_id(env_name.gym_id)
        except ValueError as error:
            raise InputError(error) from None
        if exp_id == 0 and utils.get_latest_run_id(os.path.join(folder, algo), env_name) == 0:
            raise InputError(
                f"no run of {algo} on {env_name} in {os.path.join(folder, algo)} (-f/--folder: the log folder "
                f"given to train.py; train one with: python train.py --algo {algo} --env {env_name} -f {folder})"
            )
        try:
            paths = get_model_path(exp_id, folder, algo, env_name, *args)
        except AssertionError as error:  # rl-zoo3 asserts that the run folder exists
            raise InputError(f"{error} (--exp-id {exp_id}, -f {folder})") from None
        except ValueError as error:  # no such model (--load-best, --load-checkpoint)
            raise InputError(error) from None
        check_saved_algorithm(paths[1], algo)
        return paths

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
        mock.patch.object(argparse.ArgumentParser, "parse_args", checked_options),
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
        raise InputError(
            "no display to show the agent on (DISPLAY is unset): pass --no-render, or record a video with "
            "python -m sb3_alix.runs.record_video and the same arguments"
        )
    run_zoo_script("rl_zoo3.enjoy", argv, "sb3_alix.runs.enjoy")


def command_line(main: Callable[[], None], prog: str) -> None:
    """Run ``main`` as the command ``prog``: a bad input (or a value an env refuses) ends it with one line
    and exit status 2."""
    try:
        main()
    except (InputError, ValueError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    command_line(main, "sb3_alix.runs.enjoy")
