"""train.py's command line: its own options and rl-zoo3's ``train`` options, parsed once into Python
values and checked, with the hyperparameters, before anything is built (:func:`prepare`).

Every error is one line (:class:`OneLineParser` turns argparse's usage + message into a ``ValueError``).
``-params``, ``--env-kwargs`` and ``--eval-env-kwargs`` take ``key:value`` pairs whose values are Python
expressions, as in rl-zoo3 (``batch_size:64 policy_kwargs:"dict(hidden_dim=256)"``, strings quoted:
``std_schedule:"'linear(1.0,0.1,100000)'"``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix import layout
from sb3_alix.algorithms import ALGORITHMS, check_algo
from sb3_alix.arguments import AT_LEAST_0, AT_LEAST_1, Bounds
from sb3_alix.commands import SEED_BOUNDS, OneLineParser
from sb3_alix.envs.atari import EVAL_KWARGS
from sb3_alix.envs.registration import ATARI100K_TASKS, DMC_TASKS, check_env_id
from sb3_alix.runs.validation import (
    check_action_space,
    check_env_kwargs,
    check_hyperparameters,
    check_replay_memory,
)
from sb3_alix.runs.zoo import config_for, default_config, read_config

# the paper's evaluation protocol (every 5000 agent steps = 10k frames, 10 episodes)
EVAL_FREQ, EVAL_EPISODES = 5000, 10
# the demo: real A-LIX on real pixels, budgets cut to minutes on a CPU (paper scale: 1.5M steps,
# batch 256, 2000 seed steps, 1M buffer); DMC envs also render faster
DEMO_OVERRIDES: dict[str, Any] = {
    "n_timesteps": 2000,
    "learning_starts": 1000,
    "batch_size": 64,
    "buffer_size": 10000,
}
DEMO_DMC_ENV_KWARGS = {"fast_render": True}
DEMO_EVAL_FREQ, DEMO_EVAL_EPISODES = 1000, 2
DEMO_LOG_INTERVAL = 1  # log (alix/S, train/*, rollout/*) every episode, so S can be watched
# options --resume accepts beside itself (the run's own arguments are reused)
RESUME_OPTIONS = ("--resume-fallback", "--force", "--no-progress")


def _int_in(bounds: Bounds) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an int; allowed: an int {bounds}") from None
        if not bounds.allows(value):
            raise argparse.ArgumentTypeError(f"{value} is not allowed; it must be an int {bounds}")
        return value

    parse.__name__ = f"int {bounds}"
    return parse


def _algo_key(text: str) -> str:
    try:
        check_algo(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _bool(text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r} is not a bool; allowed: True or False")


class PythonValues(argparse.Action):
    """``key:value ...`` -> ``{key: eval(value)}`` (rl-zoo3's ``StoreDict``, in its namespace), one line
    naming the pair when a value is not a Python expression."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from rl_zoo3 import utils

        pairs = {}
        for item in values:
            key, colon, text = item.partition(":")
            if not colon or not key:
                raise argparse.ArgumentError(self, f"{item!r} is not key:value")
            try:
                pairs[key] = eval(text, vars(utils))  # noqa: S307 (rl-zoo3's command-line convention)
            except Exception as error:  # noqa: BLE001
                raise argparse.ArgumentError(
                    self,
                    f"{key} = {text!r} is not a Python value ({type(error).__name__}: {error}); numbers as "
                    f"{key}:64, strings quoted as {key}:\"'text'\"",
                ) from None
        setattr(namespace, self.dest, pairs)


def _our_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("sb3-alix options")
    group.add_argument("--demo", action="store_true", help="reduced-scale run (minutes on a CPU)")
    group.add_argument("--no-progress", action="store_true", help="no progress bar")
    group.add_argument(
        "--checkpoint-freq",
        type=_int_in(AT_LEAST_0),
        default=100_000,
        metavar="N",
        help="resumable checkpoint every N agent steps (default %(default)s; 0: none)",
    )
    group.add_argument(
        "--keep-checkpoints",
        type=_int_in(AT_LEAST_1),
        default=2,
        metavar="K",
        help="keep the newest K checkpoints (default %(default)s)",
    )
    group.add_argument(
        "--resume",
        default=None,
        metavar="PATH",
        help="continue the run in PATH (a run or checkpoint folder) with its own arguments",
    )
    group.add_argument(
        "--resume-fallback",
        action="store_true",
        help="with --resume: skip damaged checkpoints, take the newest good one",
    )
    group.add_argument(
        "--force",
        action="store_true",
        help="with --resume: continue a finished run from its newest checkpoint (its final model is rewritten)",
    )


def _zoo_options(parser: argparse.ArgumentParser) -> None:
    """rl-zoo3's ``train`` options (rl_zoo3/train.py), with train.py's defaults and ranges."""
    every = Bounds(1, also=(-1,), note="none")
    add = parser.add_argument_group("rl-zoo3 options").add_argument
    add("--algo", type=_algo_key, default="td3_alix", metavar="ALGO", help=f"one of {', '.join(ALGORITHMS)}")
    add("--env", default="dmc-cheetah-run", help="environment id (default %(default)s)")
    add("-tb", "--tensorboard-log", default=None, help="TensorBoard root (default <log folder>/tensorboard)")
    add("-i", "--trained-agent", default="", help="a trained agent's .zip to continue training")
    add("--truncate-last-trajectory", type=_bool, default=True, help="with -i and HER (default True)")
    add("-n", "--n-timesteps", type=_int_in(AT_LEAST_1), default=None, help="agent steps (default: config)")
    add("--num-threads", type=_int_in(Bounds(1, also=(-1,), note="torch's default")), default=-1)
    add(
        "--log-interval",
        type=_int_in(Bounds(1, also=(-1, -2), note="algorithm's default / none")),
        default=-1,
    )
    add("--eval-freq", type=_int_in(every), default=None, help=f"agent steps (default {EVAL_FREQ})")
    add("--optimization-log-path", default=None)
    add("--eval-episodes", type=_int_in(AT_LEAST_1), default=None, help=f"default {EVAL_EPISODES}")
    add("--n-eval-envs", type=_int_in(AT_LEAST_1), default=1)
    add("--save-freq", type=_int_in(every), default=-1, help="rl-zoo3's model-only snapshots")
    add("--save-replay-buffer", action="store_true")
    add("-f", "--log-folder", default="logs")
    add("--seed", type=_int_in(SEED_BOUNDS), default=None, help="default: drawn at random and printed")
    add("--vec-env", default="dummy", choices=["dummy", "subproc"])
    add("--device", default="auto")
    add("--n-trials", type=_int_in(AT_LEAST_1), default=500)
    add("--max-total-trials", type=_int_in(AT_LEAST_1), default=None)
    add("-optimize", "--optimize-hyperparameters", action="store_true")
    add("--no-optim-plots", action="store_true")
    add("--n-jobs", type=_int_in(AT_LEAST_1), default=1)
    add("--sampler", default="tpe", choices=["random", "tpe", "auto"])
    add("--pruner", default="median", choices=["halving", "median", "none"])
    add("--n-startup-trials", type=_int_in(AT_LEAST_0), default=10)
    add("--n-evaluations", type=_int_in(AT_LEAST_1), default=None)
    add("--storage", default=None)
    add("--study-name", default=None)
    add("--trial-id", type=_int_in(AT_LEAST_0), default=None)
    add("--verbose", type=_int_in(Bounds(0, 2)), default=1)
    add("--gym-packages", nargs="+", default=[])
    add("--env-kwargs", nargs="+", action=PythonValues, help="key:value pairs for the env")
    add("--eval-env-kwargs", nargs="+", action=PythonValues, help="key:value pairs for the evaluation env")
    add("-params", "--hyperparams", nargs="+", action=PythonValues, help="key:value hyperparameter overrides")
    add(
        "-conf",
        "--conf-file",
        default=None,
        help="YAML config (default: the package's zoo_configs/<algo>.yml)",
    )
    add("-uuid", "--uuid", action="store_true")
    add("--track", action="store_true", help="track with Weights & Biases (pip install wandb)")
    add("--wandb-project-name", default="sb3")
    add("--wandb-entity", default=None)
    add("--wandb-group", default=None)
    add("-tags", "--wandb-tags", nargs="+", default=[])


def train_parser() -> OneLineParser:
    parser = OneLineParser(
        prog="train.py",
        description="Train the A-LIX agents and baselines with rl-zoo3's training loop.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _our_options(parser)
    _zoo_options(parser)
    return parser


PARSER = train_parser()


def parse(argv: list[str]) -> argparse.Namespace:
    """train.py's arguments; ``--resume`` accepts only :data:`RESUME_OPTIONS` beside it."""
    args = PARSER.parse_args(argv)
    if args.resume is not None:
        extra = [
            a for a in argv if a.startswith("-") and a.split("=")[0] not in ("--resume", *RESUME_OPTIONS)
        ]
        if extra:
            raise ValueError(f"--resume continues a run with its own arguments; drop {' '.join(extra)}")
    return args


@dataclass
class RunPlan:
    """A checked run: everything rl-zoo3's ExperimentManager needs, as Python values."""

    args: argparse.Namespace
    algo_cls: type[BaseAlgorithm]
    config_file: Path
    hyperparams: dict[str, Any]  # the config entry with the overrides, checked
    n_timesteps: int  # -n, or -1: the config's
    eval_freq: int
    eval_episodes: int
    log_interval: int  # episodes between logger dumps (-1: the algorithm's default, -2: none)
    env_kwargs: dict[str, Any]  # the training env's: the config's, --demo's, then --env-kwargs
    eval_env_kwargs: dict[str, Any]  # the training env's, the suite's evaluation protocol, --eval-env-kwargs
    tensorboard_root: Path | None
    demo: dict[str, Any]  # what --demo changed


def prepare(args: argparse.Namespace) -> RunPlan:
    """Check the run described by ``args`` (no env or model is built) and fill in train.py's defaults."""
    for module in args.gym_packages:
        importlib.import_module(module)
    if args.track and importlib.util.find_spec("wandb") is None:
        raise ValueError("--track needs Weights & Biases: pip install wandb")
    algo_cls = check_algo(args.algo)
    check_env_id(args.env)
    check_action_space(algo_cls, args.env)
    if args.trained_agent and not (
        args.trained_agent.endswith(".zip") and Path(args.trained_agent).is_file()
    ):
        raise ValueError(f"-i {args.trained_agent}: must be an existing .zip file of a trained agent")
    config_file = Path(args.conf_file) if args.conf_file else default_config(args.algo)
    config = config_for(config_file, args.env, read_config(config_file))
    check_device(args.device)
    overrides = dict(args.hyperparams or {})
    demo = dict(DEMO_OVERRIDES) if args.demo else {}
    sources = {key: f"from {config_file}" for key in config}
    sources |= {key: "from --demo" for key in demo} | {key: "from -params" for key in overrides}
    hyperparams = check_hyperparameters(
        algo_cls, {**config, **demo, **overrides}, total_steps=args.n_timesteps, sources=sources
    )
    env_kwargs, eval_env_kwargs = env_kwargs_of(args, hyperparams.get("env_kwargs") or {}, sources)
    where = (
        f" ({sources['buffer_size']})" if "buffer_size" in sources else f" ({algo_cls.__name__}'s default)"
    )
    check_replay_memory(algo_cls, hyperparams, args.env, env_kwargs, where)
    hyperparams.pop("env_kwargs", None)
    if env_kwargs:
        hyperparams["env_kwargs"] = env_kwargs  # rl-zoo3 records it in config.yml
    tb = args.tensorboard_log
    return RunPlan(
        args=args,
        algo_cls=algo_cls,
        config_file=config_file,
        hyperparams=hyperparams,
        n_timesteps=-1 if args.n_timesteps is None else args.n_timesteps,
        eval_freq=args.eval_freq or (DEMO_EVAL_FREQ if args.demo else EVAL_FREQ),
        eval_episodes=args.eval_episodes or (DEMO_EVAL_EPISODES if args.demo else EVAL_EPISODES),
        log_interval=DEMO_LOG_INTERVAL if args.demo and args.log_interval == -1 else args.log_interval,
        env_kwargs=env_kwargs,
        eval_env_kwargs=eval_env_kwargs,
        tensorboard_root=(
            layout.default_tensorboard_root(args.log_folder) if tb is None else Path(tb) if tb else None
        ),
        demo=_demo_changes(args, {key: hyperparams[key] for key in demo if key not in overrides}),
    )


def _demo_changes(args: argparse.Namespace, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """What ``--demo`` changed: ``hyperparams``, the DMC env kwargs and the log interval it set."""
    if not args.demo:
        return {}
    changes = dict(hyperparams)
    if args.env in DMC_TASKS and not set(DEMO_DMC_ENV_KWARGS) & set(args.env_kwargs or {}):
        changes["env_kwargs"] = DEMO_DMC_ENV_KWARGS
    if args.log_interval == -1:
        changes["log_interval"] = DEMO_LOG_INTERVAL
    return changes


def env_kwargs_of(
    args: argparse.Namespace, config_kwargs: dict[str, Any], sources: dict[str, str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The training and evaluation envs' kwargs, checked against the env's constructor.

    Training: the config's ``env_kwargs``, then ``--demo``'s (faster DMC rendering), then
    ``--env-kwargs``, key by key. Evaluation: the training env's (the same protocol: sticky actions,
    frame skip, image size, ...), then the suite's evaluation protocol (Atari: whole games, raw scores),
    then ``--eval-env-kwargs``."""
    demo = DEMO_DMC_ENV_KWARGS if args.demo and args.env in DMC_TASKS else {}
    check_env_kwargs(args.env, config_kwargs, f" ({sources.get('env_kwargs', 'from the config')})")
    check_env_kwargs(args.env, args.env_kwargs or {}, " (from --env-kwargs)")
    check_env_kwargs(args.env, args.eval_env_kwargs or {}, " (from --eval-env-kwargs)", "eval_env_kwargs")
    env_kwargs = {**config_kwargs, **demo, **(args.env_kwargs or {})}
    protocol = EVAL_KWARGS if args.env in ATARI100K_TASKS else {}
    return env_kwargs, {**env_kwargs, **protocol, **(args.eval_env_kwargs or {})}


def check_device(device: str) -> None:
    """``--device``: ``auto``, or a torch device that exists here (``cuda`` without CUDA is an error,
    not a silent CPU run)."""
    import torch as th

    if device == "auto":
        return
    try:
        parsed = th.device(device)
    except RuntimeError:
        raise ValueError(
            f"--device {device!r}: not a torch device; allowed: auto, cpu, cuda, cuda:N"
        ) from None
    if parsed.type == "cuda":
        if not th.cuda.is_available():
            raise ValueError(f"--device {device!r}: CUDA is not available here (torch {th.__version__})")
        if parsed.index is not None and parsed.index >= th.cuda.device_count():
            raise ValueError(f"--device {device!r}: only {th.cuda.device_count()} CUDA device(s) here")
    elif parsed.type != "cpu" and not getattr(th, parsed.type).is_available():
        raise ValueError(f"--device {device!r}: {parsed.type} is not available here")
