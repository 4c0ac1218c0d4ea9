"""Train the A-LIX agents and baselines with rl-zoo3's training loop.

    python train.py --algo td3_alix --env dmc-cheetah-run [any rl-zoo3 train option]

Our algorithm keys and env ids are registered, the config defaults to ``zoo_configs/<algo>.yml``,
TensorBoard logs default to ``logs/tensorboard``, evaluation to the paper's protocol (every
5000 agent steps = 10k frames, 10 episodes) and the progress bar is on. rl-zoo3 provides the
rest: ``-params key:value`` overrides, ``--seed``, ``--save-freq``, ``-optimize`` (Optuna), ...
Bad algo keys, env ids and hyperparameters are rejected before anything is built.

For ``atari100k-*`` ids the evaluation env defaults to whole games with unclipped scores.

Checkpoints (docs/checkpoints.md): every ``--checkpoint-freq`` agent steps (default 100000; 0: off) the
run writes a resumable checkpoint to ``<run folder>/checkpoints`` (the newest ``--keep-checkpoints``
are kept); ``python train.py --resume <run folder>`` continues it with its original arguments
(``--resume-fallback``: use the newest good checkpoint if the newest is damaged).

``--demo`` runs a reduced-scale job (a few minutes on a 2-core CPU; the numbers it changes are
printed) instead of the paper's budget.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from unittest import mock

import sb3_alix  # noqa: F401  (MUJOCO_GL default, env ids)
from sb3_alix.checkpoints import CheckpointError, find_checkpoint
from sb3_alix.envs.atari import EVAL_KWARGS
from sb3_alix.experiment import TRAIN_ARGS, ResumableExperimentManager, run_folder_of
from sb3_alix.zoo import (
    check_action_space,
    check_algo,
    check_env_id,
    check_hyperparameters,
    config_for,
    default_config,
    register_with_rl_zoo,
)

# the demo: real A-LIX on real pixels, budgets cut to minutes on this CPU (paper scale: 1.5M steps,
# batch 256, 2000 seed steps, 1M buffer)
DEMO_OVERRIDES = {
    "n_timesteps": 2000,
    "learning_starts": 1000,
    "batch_size": 64,
    "buffer_size": 10000,
    "env_kwargs": {"fast_render": True},
}
DEMO_EVAL = {"--eval-freq": "1000", "--eval-episodes": "2"}


def _our_parser() -> argparse.ArgumentParser:
    """The options train.py adds to rl-zoo3's (listed first by ``--help``)."""
    parser = argparse.ArgumentParser(
        add_help=False, usage=argparse.SUPPRESS, description="sb3-alix options (rl-zoo3's follow):"
    )
    parser.add_argument("--demo", action="store_true", help="reduced-scale run (minutes on a CPU)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--checkpoint-freq",
        type=int,
        default=100_000,
        metavar="N",
        help="resumable checkpoint every N agent steps (default %(default)s; 0: none)",
    )
    parser.add_argument(
        "--keep-checkpoints",
        type=int,
        default=2,
        metavar="K",
        help="keep the newest K checkpoints (default %(default)s)",
    )
    parser.add_argument(
        "--resume",
        default=None,
        metavar="PATH",
        help="continue the run in PATH (a run or checkpoint folder) with its own arguments",
    )
    parser.add_argument(
        "--resume-fallback",
        action="store_true",
        help="with --resume: skip damaged checkpoints, take the newest good one",
    )
    return parser


OUR_PARSER = _our_parser()


def _pre_parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """Our options and the rl-zoo3 options train.py reads too; the rest goes to rl-zoo3 untouched."""
    parser = argparse.ArgumentParser(add_help=False, parents=[OUR_PARSER])
    parser.add_argument("--algo", default="td3_alix")
    parser.add_argument("--env", default="dmc-cheetah-run")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-params", "--hyperparams", nargs="+", default=[])
    parser.add_argument("-f", "--log-folder", default="logs")
    parser.add_argument("-tb", "--tensorboard-log", default=None)
    return parser.parse_known_args(argv)


RESUME_ALLOWED = {"--resume", "--resume-fallback", "--no-progress"}


def resolve_resume(argv: list[str]) -> tuple[list[str], Path | None]:
    """For ``--resume PATH``: the run's original train.py arguments and the checkpoint to continue from."""
    args, _ = _pre_parse(argv)
    if args.resume is None:
        return argv, None
    extra = [a for a in argv if a.startswith("-") and a.split("=")[0] not in RESUME_ALLOWED]
    if extra:
        raise ValueError(f"--resume continues a run with its own arguments; drop {' '.join(extra)}")
    try:
        checkpoint = find_checkpoint(args.resume, fallback=args.resume_fallback)
    except CheckpointError as error:
        raise ValueError(str(error)) from error
    saved = run_folder_of(checkpoint) / TRAIN_ARGS
    if not saved.is_file():
        raise ValueError(f"{saved} is missing: the run folder was not made by train.py")
    original = json.loads(saved.read_text())
    if Path(original["cwd"]).resolve() != Path.cwd().resolve():
        print(f"Resuming in {original['cwd']}, where the run started (its paths are relative to it)")
        os.chdir(original["cwd"])
    return original["argv"] + (["--no-progress"] if args.no_progress else []), checkpoint.resolve()


def _params_dict(pairs: list[str]) -> dict:
    from rl_zoo3.utils import StoreDict

    namespace = argparse.Namespace()
    if pairs:
        StoreDict(option_strings=["-params"], dest="params")(None, namespace, pairs)
    return dict(getattr(namespace, "params", {}) or {})


def build_zoo_argv(argv: list[str]) -> tuple[list[str], argparse.Namespace]:
    """Validate our arguments and return the argv for ``rl_zoo3.train.train``."""
    args, rest = _pre_parse(argv)
    if "-h" in rest or "--help" in rest:
        print(OUR_PARSER.format_help())
        return ["--help"], args
    algo_cls = check_algo(args.algo)
    check_env_id(args.env)
    check_action_space(algo_cls, args.env)
    if args.checkpoint_freq < 0 or args.keep_checkpoints < 1:
        raise ValueError(
            f"--checkpoint-freq must be >= 0 and --keep-checkpoints >= 1, got {args.checkpoint_freq} and "
            f"{args.keep_checkpoints}"
        )
    config_file = Path(args.conf_file) if args.conf_file else default_config(args.algo)
    if not config_file.is_file():
        raise ValueError(f"config file {config_file} does not exist")
    overrides = _params_dict(args.hyperparams)
    if args.demo:
        overrides = {**DEMO_OVERRIDES, **overrides}
    check_hyperparameters(algo_cls, {**config_for(config_file, args.env), **overrides})

    zoo_argv = ["--algo", args.algo, "--env", args.env, "-conf", str(config_file), "-f", args.log_folder]
    zoo_argv += ["-tb", args.tensorboard_log or os.path.join(args.log_folder, "tensorboard")]
    if overrides:
        zoo_argv += ["-params", *(f"{k}:{v!r}" for k, v in overrides.items())]
    defaults = DEMO_EVAL if args.demo else {"--eval-freq": "5000", "--eval-episodes": "10"}
    for flag, value in defaults.items():
        if flag not in rest:
            zoo_argv += [flag, value]
    if args.env.startswith("atari100k-") and "--eval-env-kwargs" not in rest:
        # the paper scores whole games with raw rewards; training clips them
        zoo_argv += ["--eval-env-kwargs", *(f"{k}:{v}" for k, v in EVAL_KWARGS.items())]
    if not args.no_progress:
        zoo_argv.append("--progress")
    return zoo_argv + rest, args


def print_summary(args: argparse.Namespace, run_dir: Path) -> None:
    env_name = args.env
    tb_root = Path(args.tensorboard_log or os.path.join(args.log_folder, "tensorboard"), env_name)
    print("\n" + "=" * 72)
    print(f"Run folder:      {run_dir}  (model, config, evaluations.npz)")
    print(f"TensorBoard:     {tb_root}  ->  tensorboard --logdir {tb_root}")
    print("Watch alix/S (shift radius, px), alix/nd (ND of the final feature gradient), train/*, eval/*.")
    print("=" * 72)


def main(argv: list[str] | None = None) -> None:
    argv, resume_from = resolve_resume(list(sys.argv[1:] if argv is None else argv))
    zoo_argv, args = build_zoo_argv(argv)
    register_with_rl_zoo()
    if args.demo:
        print(f"Demo run (reduced scale, not the paper's budget): {DEMO_OVERRIDES} {DEMO_EVAL}")
    import rl_zoo3.train

    managers: list[ResumableExperimentManager] = []

    def experiment_manager(*manager_args, **manager_kwargs) -> ResumableExperimentManager:
        manager = ResumableExperimentManager(
            *manager_args,
            checkpoint_freq=args.checkpoint_freq,
            keep_checkpoints=args.keep_checkpoints,
            train_argv=[a for a in argv if a != "--no-progress"],
            resume_from=resume_from,
            **manager_kwargs,
        )
        managers.append(manager)
        return manager

    # rl-zoo3's train() parses its options and builds the experiment; ours adds checkpoints and resuming
    sys.argv = ["train.py", *zoo_argv]
    with mock.patch.object(rl_zoo3.train, "ExperimentManager", experiment_manager):
        rl_zoo3.train.train()
    if managers:
        print_summary(args, Path(managers[0].save_path))


if __name__ == "__main__":
    try:
        main()
    except (ValueError, CheckpointError) as error:
        sys.exit(f"train.py: error: {error}")
