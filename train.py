"""Train the A-LIX agents and baselines with rl-zoo3's training loop.

    python train.py --algo td3_alix --env dmc-cheetah-run [any rl-zoo3 train option]

Our algorithm keys and env ids are registered, the config defaults to ``zoo_configs/<algo>.yml``,
TensorBoard logs default to ``logs/tensorboard``, evaluation to the paper's protocol (every
5000 agent steps = 10k frames, 10 episodes) and the progress bar is on. rl-zoo3 provides the
rest: ``-params key:value`` overrides, ``--seed``, ``--save-freq``, ``-optimize`` (Optuna), ...
Bad algo keys, env ids and hyperparameters are rejected before anything is built.

For ``atari100k-*`` ids the evaluation env defaults to whole games with unclipped scores.

``--demo`` runs a reduced-scale job (a few minutes on a 2-core CPU; the numbers it changes are
printed) instead of the paper's budget.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import sb3_alix  # noqa: F401  (MUJOCO_GL default, env ids)
from sb3_alix.envs.atari import EVAL_KWARGS
from sb3_alix.zoo import (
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


def _pre_parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default="td3_alix")
    parser.add_argument("--env", default="dmc-cheetah-run")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-params", "--hyperparams", nargs="+", default=[])
    parser.add_argument("-f", "--log-folder", default="logs")
    parser.add_argument("-tb", "--tensorboard-log", default=None)
    parser.add_argument("--demo", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_known_args(argv)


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
        return ["--help"], args
    algo_cls = check_algo(args.algo)
    check_env_id(args.env)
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


def print_summary(args: argparse.Namespace) -> None:
    from rl_zoo3.utils import get_latest_run_id

    env_name = args.env
    run_id = get_latest_run_id(os.path.join(args.log_folder, args.algo), env_name)
    run_dir = Path(args.log_folder, args.algo, f"{env_name}_{run_id}")
    tb_root = Path(args.tensorboard_log or os.path.join(args.log_folder, "tensorboard"), env_name)
    print("\n" + "=" * 72)
    print(f"Run folder:      {run_dir}  (model, config, evaluations.npz)")
    print(f"TensorBoard:     {tb_root}  ->  tensorboard --logdir {tb_root}")
    print("Watch alix/S (shift radius, px), alix/nd (ND of the final feature gradient), train/*, eval/*.")
    print("=" * 72)


def main(argv: list[str] | None = None) -> None:
    zoo_argv, args = build_zoo_argv(list(sys.argv[1:] if argv is None else argv))
    register_with_rl_zoo()
    if args.demo:
        print(f"Demo run (reduced scale, not the paper's budget): {DEMO_OVERRIDES} {DEMO_EVAL}")
    from rl_zoo3.train import train

    sys.argv = ["train.py", *zoo_argv]
    train()
    if zoo_argv != ["--help"]:
        print_summary(args)


if __name__ == "__main__":
    try:
        main()
    except ValueError as error:
        sys.exit(f"train.py: error: {error}")
