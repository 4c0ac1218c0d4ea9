"""The training command's own options (:class:`TrainOptions`) and the checked plan of a run
(:func:`prepare`): rl-zoo3's parsed arguments and ours, checked with the hyperparameters before anything
is built.

rl-zoo3 parses every other option (``python -m rl_zoo3.train``'s, listed in :data:`sb3_alix.runs.zoo.TRAIN_OPTIONS`);
where our defaults differ from its own they are put before the user's arguments
(:meth:`TrainOptions.zoo_defaults`), so that what the user types wins. ``-params``, ``--env-kwargs`` and
``--eval-env-kwargs`` take rl-zoo3's ``key:value`` pairs whose values are Python expressions
(``batch_size:64 policy_kwargs:"dict(hidden_dim=256)"``, strings quoted: ``std_schedule:"'linear(1.0,0.1,100000)'"``).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix import layout
from sb3_alix.algorithms import check_algo
from sb3_alix.checks import BadArgument, require
from sb3_alix.commands import option
from sb3_alix.envs.atari import EVAL_KWARGS
from sb3_alix.envs.registration import ATARI100K_TASKS, DMC_TASKS, check_env_id
from sb3_alix.runs.validation import (
    check_action_space,
    check_env_kwargs,
    check_hyperparameters,
    check_replay_memory,
)
from sb3_alix.runs.zoo import config_for, default_config, read_config

DEFAULT_ALGO, DEFAULT_ENV = "td3_alix", "dmc-cheetah-run"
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
# -tb's default: the log folder's tensorboard/ (rl-zoo3's: none)
DEFAULT_TENSORBOARD = "<log folder>/tensorboard"
# options --resume accepts beside itself (the run's own arguments are reused)
RESUME_OPTIONS = ("--resume-fallback", "--force", "--no-progress")


@dataclass(frozen=True)
class TrainOptions:
    """The options of the training command beside rl-zoo3's."""

    demo: bool = option(False, help="reduced-scale run (minutes on a CPU)")
    no_progress: bool = option(False, help="no progress bar")
    checkpoint_freq: int = option(
        100_000, at_least=0, metavar="N", help="resumable checkpoint every N agent steps (0: none)"
    )
    keep_checkpoints: int = option(2, at_least=1, metavar="K", help="keep the newest K checkpoints")
    resume: str | None = option(
        None,
        metavar="PATH",
        help="continue the run in PATH (a run or checkpoint folder) with its own arguments",
    )
    resume_fallback: bool = option(
        False, help="with --resume: skip damaged checkpoints, take the newest good one"
    )
    force: bool = option(
        False,
        help="with --resume: continue a finished run from its newest checkpoint (its final model is rewritten)",
    )

    def zoo_defaults(self) -> list[str]:
        """Our defaults of rl-zoo3 options, as arguments put before the user's."""
        eval_freq, episodes = (
            (DEMO_EVAL_FREQ, DEMO_EVAL_EPISODES) if self.demo else (EVAL_FREQ, EVAL_EPISODES)
        )
        defaults = ["--algo", DEFAULT_ALGO, "--env", DEFAULT_ENV, "-tb", DEFAULT_TENSORBOARD]
        defaults += ["--eval-freq", str(eval_freq), "--eval-episodes", str(episodes)]
        defaults += ["--log-interval", str(DEMO_LOG_INTERVAL)] if self.demo else []
        return defaults + ([] if self.no_progress else ["--progress"])


DEFAULTS_HELP = (
    "sb3-alix's defaults of rl-zoo3 options: "
    f"--algo {DEFAULT_ALGO}, --env {DEFAULT_ENV}, -tb {DEFAULT_TENSORBOARD} ('' for none), "
    f"--eval-freq {EVAL_FREQ} and --eval-episodes {EVAL_EPISODES} (the paper's protocol; --demo: "
    f"{DEMO_EVAL_FREQ} and {DEMO_EVAL_EPISODES}, --log-interval {DEMO_LOG_INTERVAL}), --progress "
    "(--no-progress: off), -conf: the package's zoo_configs/<algo>.yml."
)


@dataclass
class RunPlan:
    """A checked run: rl-zoo3's arguments, ours, and what they resolve to, as Python values."""

    args: argparse.Namespace  # rl-zoo3's parsed arguments
    options: TrainOptions
    algo_cls: type[BaseAlgorithm]
    config_file: Path
    hyperparams: dict[str, Any]  # the config entry with the overrides, checked
    env_kwargs: dict[str, Any]  # the training env's: the config's, --demo's, then --env-kwargs
    eval_env_kwargs: dict[str, Any]  # the training env's, the suite's evaluation protocol, --eval-env-kwargs
    tensorboard_root: Path | None
    demo: dict[str, Any]  # what --demo changed


def prepare(args: argparse.Namespace, options: TrainOptions) -> RunPlan:
    """Check the run described by rl-zoo3's ``args`` (their ranges checked as parsed:
    :class:`~sb3_alix.runs.validation.CheckedTrainParser`) and our ``options``; no env or model is built."""
    if args.trained_agent:
        require(
            args.trained_agent.endswith(".zip") and Path(args.trained_agent).is_file(),
            "-i",
            args.trained_agent,
            "an existing .zip file of a trained agent",
        )
    algo_cls = check_algo(args.algo)
    check_env_id(args.env)
    check_action_space(algo_cls, args.env)
    config_file = Path(args.conf_file) if args.conf_file else default_config(args.algo)
    config = config_for(config_file, args.env, read_config(config_file))
    check_device(args.device)
    overrides = dict(args.hyperparams or {})
    demo = dict(DEMO_OVERRIDES) if options.demo else {}
    sources = {key: f"from {config_file}" for key in config}
    sources |= {key: "from --demo" for key in demo} | {key: "from -params" for key in overrides}
    hyperparams, unbuilt = check_hyperparameters(
        algo_cls, {**config, **demo, **overrides}, sources, total_steps(args), args.device
    )
    env_kwargs, eval_env_kwargs = env_kwargs_of(args, options, hyperparams.get("env_kwargs") or {}, sources)
    if "replay_buffer_class" not in hyperparams:
        where = sources.get("buffer_size", f"{algo_cls.__name__}'s default")
        check_replay_memory(unbuilt.buffer_size, args.env, env_kwargs, where)
    hyperparams.pop("env_kwargs", None)
    if env_kwargs:
        hyperparams["env_kwargs"] = env_kwargs  # rl-zoo3 records it in config.yml
    return RunPlan(
        args=args,
        options=options,
        algo_cls=algo_cls,
        config_file=config_file,
        hyperparams=hyperparams,
        env_kwargs=env_kwargs,
        eval_env_kwargs=eval_env_kwargs,
        tensorboard_root=_tensorboard_root(args),
        demo=_demo_changes(args, options, {key: hyperparams[key] for key in demo if key not in overrides}),
    )


def total_steps(args: argparse.Namespace) -> int | None:
    return None if args.n_timesteps == -1 else args.n_timesteps


def _tensorboard_root(args: argparse.Namespace) -> Path | None:
    """``-tb``: a folder, '' for none, or (the default) the log folder's ``tensorboard/``."""
    if args.tensorboard_log == DEFAULT_TENSORBOARD:
        return layout.default_tensorboard_root(args.log_folder)
    return Path(args.tensorboard_log) if args.tensorboard_log else None


def _demo_changes(
    args: argparse.Namespace, options: TrainOptions, hyperparams: dict[str, Any]
) -> dict[str, Any]:
    """What ``--demo`` changed: ``hyperparams``, the DMC env kwargs and the log interval."""
    if not options.demo:
        return {}
    changes = dict(hyperparams)
    if args.env in DMC_TASKS and not set(DEMO_DMC_ENV_KWARGS) & set(args.env_kwargs or {}):
        changes["env_kwargs"] = DEMO_DMC_ENV_KWARGS
    if args.log_interval == DEMO_LOG_INTERVAL:
        changes["log_interval"] = DEMO_LOG_INTERVAL
    return changes


def env_kwargs_of(
    args: argparse.Namespace, options: TrainOptions, config_kwargs: dict[str, Any], sources: dict[str, str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The training and evaluation envs' kwargs, checked against the env's constructor.

    Training: the config's ``env_kwargs``, then ``--demo``'s (faster DMC rendering), then
    ``--env-kwargs``, key by key. Evaluation: the training env's (the same protocol: sticky actions,
    frame skip, image size, ...), then the suite's evaluation protocol (Atari: whole games, raw scores),
    then ``--eval-env-kwargs``."""
    demo = DEMO_DMC_ENV_KWARGS if options.demo and args.env in DMC_TASKS else {}
    check_env_kwargs(args.env, config_kwargs, sources.get("env_kwargs", "from the config"))
    check_env_kwargs(args.env, args.env_kwargs or {}, "from --env-kwargs")
    check_env_kwargs(args.env, args.eval_env_kwargs or {}, "from --eval-env-kwargs", "eval_env_kwargs")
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
        raise BadArgument("--device", device, "auto, cpu, cuda or cuda:N") from None
    if parsed.type == "cuda":
        require(
            th.cuda.is_available(),
            "--device",
            device,
            f"auto or cpu: CUDA is not available here (torch {th.__version__})",
        )
        count = th.cuda.device_count()
        require(
            parsed.index is None or parsed.index < count,
            "--device",
            device,
            f"cuda:0 to cuda:{count - 1} here",
        )
    elif parsed.type != "cpu":
        require(
            getattr(th, parsed.type).is_available(),
            "--device",
            device,
            f"auto or cpu: {parsed.type} is not available here",
        )
