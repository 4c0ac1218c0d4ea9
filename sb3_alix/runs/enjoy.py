"""Watch a trained agent: rl-zoo3's own ``enjoy`` command, with this package's algorithm keys and env ids.

    python -m sb3_alix.runs.enjoy --algo td3_alix --env dmc-cheetah-run [-f logs] [--exp-id N] [-n STEPS]
        [--load-best | --load-checkpoint STEPS | --load-last-checkpoint] [--no-render] [--stochastic] ...

Every option is rl-zoo3's (``--help`` lists them), run through the seam train uses
(:func:`sb3_alix.runs.zoo.run_zoo_command`, which registers our keys). What differs from ``python -m
rl_zoo3.enjoy`` lives with its owner:

* ``-f`` defaults to :data:`LOG_FOLDER`, where train.py writes its runs (rl-zoo3's default,
  ``rl-trained-agents``, answers a missing run with a Hugging Face Hub download);
* a model loads without allocating its replay buffer (1M DMC transitions: ~21 GB): our agents' ``load``
  (:class:`sb3_alix.common.off_policy.ALIXOffPolicyAlgorithm`);
* the zip of another algorithm than ``--algo``'s is refused before any env is built, naming the key to
  use (:func:`check_saved_by`);
* the frames: rl-zoo3 asks the env for ``render_mode="human"``, and ``gym.make`` shows our envs'
  ``rgb_array`` frames in a pygame window at the env's ``render_fps`` (gymnasium's ``HumanRendering``);
  with no display SDL draws them offscreen. ``--no-render`` skips the window and its frame-rate wait
  (each episode's return is still printed); ``python -m sb3_alix.runs.record_video`` records a video;
* bad input (no such run folder or model, an unknown env id, ``--env-kwargs`` the env does not take,
  another algorithm's zip) ends in one line and exit status 2 (:func:`sb3_alix.commands.run_command`),
  before any env is built where rl-zoo3 would find out later (:func:`check_inputs`).

``atari100k-*`` games are played with the run's training env (clipped rewards); pass ``--env-kwargs
clip_rewards:False terminal_on_life_loss:False`` (:data:`sb3_alix.envs.atari.EVAL_KWARGS`) for whole
games with the raw game score as each episode's return. ``--load-checkpoint N`` loads rl-zoo3's
``rl_model_N_steps.zip`` (written with ``--save-freq``).
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
from huggingface_sb3 import EnvironmentName

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.checks import BadArgument, require
from sb3_alix.commands import OneLineParser, run_command
from sb3_alix.common.off_policy import saved_by
from sb3_alix.envs.registration import check_env_id
from sb3_alix.runs.validation import check_env_kwargs
from sb3_alix.runs.zoo import pair_value, register_with_rl_zoo, run_zoo_command

PROG = "sb3_alix.runs.enjoy"
LOG_FOLDER = "logs"
"""The default ``-f``: the log folder train.py writes its runs to (rl-zoo3 train's default)."""

MODEL_OPTIONS = OneLineParser(add_help=False)
"""The options of rl-zoo3's enjoy and record_video read before they run: those that pick the model zip
(``get_model_path``'s), ``--env-kwargs`` and ``-n``."""
MODEL_OPTIONS.add_argument("--env", type=EnvironmentName)
MODEL_OPTIONS.add_argument("-f", "--folder")
MODEL_OPTIONS.add_argument("--algo")
MODEL_OPTIONS.add_argument("--exp-id", type=int, default=0)  # rl-zoo3's default: the latest run
MODEL_OPTIONS.add_argument("--load-best", action="store_true")
MODEL_OPTIONS.add_argument("--load-checkpoint", type=int)
MODEL_OPTIONS.add_argument("--load-last-checkpoint", action="store_true")
MODEL_OPTIONS.add_argument("--env-kwargs", nargs="+", default=[])
MODEL_OPTIONS.add_argument("-n", "--n-timesteps", type=int, default=1000)  # rl-zoo3's default


def read_env_kwargs(pairs: list[str]) -> dict[str, Any]:
    """``--env-kwargs`` as rl-zoo3's ``StoreDict`` reads them (``key:value``, :func:`~sb3_alix.runs.zoo.pair_value`);
    a pair it cannot read is refused."""
    kwargs = {}
    for pair in pairs:
        key, _, text = pair.partition(":")
        try:
            kwargs[key] = pair_value(text)
        except Exception:  # noqa: BLE001 (whatever the text raises)
            allowed = "key:value pairs of Python values, e.g. image_size:64 clip_rewards:False"
            raise BadArgument("--env-kwargs", pair, allowed) from None
    return kwargs


def check_inputs(argv: list[str], command: str) -> None:
    """Refuse, before any env is built, ``--env-kwargs`` that the env does not take
    (:func:`~sb3_alix.runs.validation.check_env_kwargs`) and record_video's ``-n`` < 1; input rl-zoo3's
    parser refuses itself (a malformed number, ``--help``) is left to it."""
    try:
        args, rest = MODEL_OPTIONS.parse_known_args(argv)
    except ValueError:
        return
    if {"-h", "--help"} & set(rest):
        return
    if command == "record_video":
        require(args.n_timesteps >= 1, "-n", args.n_timesteps, "an int >= 1 (the steps recorded)")
    if args.env is not None and args.env_kwargs:
        check_env_id(args.env.gym_id)
        kwargs = read_env_kwargs(args.env_kwargs)
        check_env_kwargs(args.env.gym_id, kwargs, where="from --env-kwargs", option="env_kwargs")


def check_saved_by(argv: list[str]) -> None:
    """Refuse the zip rl-zoo3's enjoy / record_video would load from ``argv`` (found as they find it, by
    ``get_model_path``) where another class than ``--algo``'s saved it (:func:`saved_by`), naming the
    key of the one that did; input rl-zoo3 refuses itself (no such run or model, ``--help``) is left
    to it."""
    from rl_zoo3.utils import ALGOS, get_model_path

    register_with_rl_zoo()
    try:
        args, rest = MODEL_OPTIONS.parse_known_args(argv)
    except ValueError:
        return
    if args.algo not in ALGOS or args.env is None or {"-h", "--help"} & set(rest):
        return
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # its "Loading latest experiment": rl-zoo3 prints it
            _, path, _ = get_model_path(
                args.exp_id,
                args.folder,
                args.algo,
                args.env,
                args.load_best,
                args.load_checkpoint,
                args.load_last_checkpoint,
            )
    except (AssertionError, ValueError):
        return
    saver = saved_by(path)
    if saver in (None, ALGOS[args.algo].__name__):
        return
    if not saver:
        raise ValueError(
            f"--algo {args.algo}: {path} was not saved by an sb3-alix agent (its data names none)"
        )
    keys = [key for key, cls in ALGORITHMS.items() if cls.__name__ == saver]
    allowed = f"; use --algo {keys[0]}" if keys else f", which no --algo key loads: load it with {saver}.load"
    raise ValueError(f"--algo {args.algo}: {path} was saved by {saver}{allowed}")


def zoo_main(command: str, prog: str) -> Callable[[list[str]], None]:
    """rl-zoo3's ``enjoy`` or ``record_video`` as ``prog``'s main for :func:`run_command`: ``-f``
    defaults to :data:`LOG_FOLDER` (a later ``-f`` wins), and rl-zoo3's answers to bad input are
    ``ValueError`` s: its ``assert`` that the run folder exists, and the ``KeyError`` of an env id
    gymnasium does not know (which :func:`~sb3_alix.envs.registration.check_env_id` names the closest
    ids of). Bad ``--env-kwargs`` and ``-n`` (:func:`check_inputs`) and another algorithm's zip
    (:func:`check_saved_by`) are refused first."""

    def main(argv: list[str]) -> None:
        zoo_argv = ["-f", LOG_FOLDER, *argv]
        check_inputs(zoo_argv, command)
        check_saved_by(zoo_argv)
        try:
            run_zoo_command(command, zoo_argv, prog)
        except AssertionError as error:
            raise ValueError(error) from None
        except KeyError as error:
            key = error.args[0] if error.args else None
            if isinstance(key, str) and key not in gym.registry:
                check_env_id(key)
            raise

    return main


def main(argv: Sequence[str] | None = None) -> int:
    """The command (``python -m sb3_alix.runs.enjoy``, ``sb3-alix-enjoy``); returns its exit status."""
    return run_command(PROG, zoo_main("enjoy", PROG), argv)


if __name__ == "__main__":
    sys.exit(main())
