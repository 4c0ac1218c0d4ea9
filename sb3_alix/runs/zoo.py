"""The one seam into rl-zoo3, shared by train, enjoy and record_video; our keys' configs and samplers.

rl-zoo3's commands are functions (``rl_zoo3.train.train``, ``rl_zoo3.enjoy.enjoy``) or a script
(``rl_zoo3.record_video``) that build their parser inside and read ``sys.argv``; they then look up two
names: the shared ``ALGOS`` registry (rl-zoo3's extension point: :func:`register_with_rl_zoo` adds our
keys) and, in train, the ``ExperimentManager`` class. :func:`run_zoo_command` runs one of them on an
argument list, with our keys registered and, for train, our manager as the ``ExperimentManager`` it
builds for the length of the call. That one name is the smallest seam: everything before the manager
(rl-zoo3's parser, seeding, W&B) and its whole ``train()`` path stay rl-zoo3's, and our manager receives
every option rl-zoo3 parsed (its ``args``), passed on by keyword (:func:`manager_arguments`).

Its parser is built as ours (:class:`~sb3_alix.commands.OneLineParser`: a bad option is one line), the
other seam; :func:`parse_train_arguments` reads a command line with it alone (the sweep checks each run
so). What we read of rl-zoo3 is listed here, :data:`TRAIN_OPTIONS` and :data:`MANAGER_PARAMETERS`;
tests/test_zoo_drift.py compares them with the installed rl-zoo3 and fails the day one we rely on is
dropped or renamed. The checks of the hyperparameters are :mod:`sb3_alix.runs.validation`'s.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import io
import runpy
import sys
import types
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.commands import OneLineParser
from sb3_alix.dqn_alix import DQNALIX

# the per-key configs, package data (the checkout's root zoo_configs/ links here)
CONFIG_DIR = Path(__file__).resolve().parents[1] / "zoo_configs"

# hyperparameter keys rl-zoo3's ExperimentManager consumes itself before building the model (its action
# noise keys are left out: our algorithms take no ``action_noise``)
ZOO_KEYS = (
    "n_timesteps", "n_envs", "normalize", "frame_stack", "env_wrapper", "vec_env_wrapper", "callback",
    "monitor_kwargs", "env_kwargs",
)  # fmt: skip
# keys whose string values rl-zoo3 evaluates as Python (e.g. "dict(hidden_dim=256)" in the configs)
ZOO_EVALUATED = ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs")


def sample_td3_alix_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna search space around the paper's DMC settings."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 1e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "n_steps": trial.suggest_categorical("n_steps", [1, 3, 5]),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02]),
        "std_schedule": trial.suggest_categorical(
            "std_schedule", ["linear(1.0,0.1,100000)", "linear(1.0,0.1,500000)", "0.2"]
        ),
    }


def sample_dqn_alix_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna search space around the paper's Atari 100k settings (table 7)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 3e-5, 1e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [1, 3, 5, 10]),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [1, 2]),
        "target_update_interval": trial.suggest_categorical("target_update_interval", [1, 2000]),
    }


SAMPLERS = {
    key: sample_dqn_alix_params if issubclass(cls, DQNALIX) else sample_td3_alix_params
    for key, cls in ALGORITHMS.items()
}


def default_config(algo: str) -> Path:
    return CONFIG_DIR / f"{algo}.yml"


def read_config(config_file: str | Path) -> dict[str, Any]:
    """The hyperparameter table of a YAML config (``{env id or 'default': {key: value}}``)."""
    config_file = Path(config_file)
    if not config_file.is_file():
        raise ValueError(f"config file {config_file} does not exist")
    if config_file.suffix not in (".yml", ".yaml"):
        raise ValueError(f"config file {config_file}: train.py reads YAML configs (.yml, .yaml)")
    with open(config_file) as f:
        table = yaml.safe_load(f)
    if not isinstance(table, dict):
        raise ValueError(f"config file {config_file} is not a YAML mapping of env ids to hyperparameters")
    return table


def config_for(config_file: str | Path, env_id: str, table: dict[str, Any] | None = None) -> dict[str, Any]:
    """The hyperparameters rl-zoo3 picks for ``env_id`` from ``config_file`` (its own lookup order);
    ``table``: the file's contents when already read (:func:`read_config`)."""
    table = read_config(config_file) if table is None else table
    if env_id in table:
        return dict(table[env_id])
    if "default" in table:
        return dict(table["default"])
    raise ValueError(f"{config_file} has no entry for {env_id!r} and no 'default' entry")


# the option strings of rl-zoo3's ``train`` parser that we read or set, by destination (as of rl-zoo3 2.9;
# tests/test_zoo_drift.py)
TRAIN_OPTIONS: dict[str, tuple[str, ...]] = {
    "algo": ("--algo",),
    "env": ("--env",),
    "tensorboard_log": ("-tb", "--tensorboard-log"),
    "trained_agent": ("-i", "--trained-agent"),
    "n_timesteps": ("-n", "--n-timesteps"),
    "num_threads": ("--num-threads",),
    "log_interval": ("--log-interval",),
    "eval_freq": ("--eval-freq",),
    "eval_episodes": ("--eval-episodes",),
    "n_eval_envs": ("--n-eval-envs",),
    "save_freq": ("--save-freq",),
    "log_folder": ("-f", "--log-folder"),
    "seed": ("--seed",),
    "device": ("--device",),
    "n_trials": ("--n-trials",),
    "max_total_trials": ("--max-total-trials",),
    "n_jobs": ("--n-jobs",),
    "n_startup_trials": ("--n-startup-trials",),
    "n_evaluations": ("--n-evaluations",),
    "trial_id": ("--trial-id",),
    "verbose": ("--verbose",),
    "env_kwargs": ("--env-kwargs",),
    "eval_env_kwargs": ("--eval-env-kwargs",),
    "hyperparams": ("-params", "--hyperparams"),
    "conf_file": ("-conf", "--conf-file"),
    "track": ("--track",),
    "progress": ("-P", "--progress"),
}
# the parameters of rl-zoo3's ExperimentManager.__init__ that our manager reads or sets (it passes every
# one on by keyword)
MANAGER_PARAMETERS: tuple[str, ...] = (
    "args", "tensorboard_log", "hyperparams", "env_kwargs", "eval_env_kwargs", "config", "uuid_str",
)  # fmt: skip


def manager_arguments(args: tuple[Any, ...], kwargs: dict[str, Any]) -> dict[str, Any]:
    """rl-zoo3's call of ``ExperimentManager(...)`` (positional and keyword arguments) as keywords."""
    from rl_zoo3.exp_manager import ExperimentManager

    bound = inspect.signature(ExperimentManager.__init__).bind(None, *args, **kwargs)
    return {name: value for name, value in list(bound.arguments.items())[1:]}


def pair_value(text: str) -> Any:
    """The value of a ``key:value`` pair of ``-params`` / ``--env-kwargs`` as rl-zoo3's ``StoreDict`` reads
    it: ``text`` evaluated in ``rl_zoo3.utils``' namespace (raises what the evaluation raises)."""
    from rl_zoo3 import utils

    return eval(text, vars(utils))  # noqa: S307 (rl-zoo3's command-line convention)


def register_with_rl_zoo() -> None:
    """Add our algorithms to rl-zoo3's (shared) registries; harmless to call twice."""
    from rl_zoo3 import hyperparams_opt, utils

    utils.ALGOS.update(ALGORITHMS)
    hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)
    hyperparams_opt.HYPERPARAMS_CONVERTER.update({key: dict for key in ALGORITHMS})


@contextlib.contextmanager
def _arguments(prog: str, argv: Sequence[str]) -> Iterator[None]:
    saved = sys.argv
    sys.argv = [prog, *argv]
    try:
        yield
    finally:
        sys.argv = saved


def run_zoo_command(
    command: str,
    argv: Sequence[str],
    prog: str,
    manager: Callable[..., Any] | None = None,
    parser: type[argparse.ArgumentParser] = OneLineParser,
) -> None:
    """Run rl-zoo3's ``command`` (``train``, ``enjoy`` or ``record_video``) on ``argv`` as ``python -m
    rl_zoo3.<command>`` would (``prog``: the name in its usage line), with our keys registered; for
    train, ``manager`` is the ``ExperimentManager`` it builds (called with rl-zoo3's arguments) and
    ``parser`` the class of its parser (ours refuses a bad option with one ``ValueError`` line)."""
    register_with_rl_zoo()
    with _arguments(prog, argv):
        if command == "record_video":  # a script, not a function
            runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)
        elif command == "enjoy":
            from rl_zoo3.enjoy import enjoy

            enjoy()
        else:
            import rl_zoo3.train as zoo_train

            standard = zoo_train.ExperimentManager, zoo_train.argparse
            zoo_train.ExperimentManager = manager or standard[0]
            zoo_train.argparse = types.SimpleNamespace(**{**vars(argparse), "ArgumentParser": parser})
            try:
                zoo_train.train()
            finally:
                zoo_train.ExperimentManager, zoo_train.argparse = standard


class _Parsed(Exception):  # noqa: N818 (not an error)
    def __init__(self, namespace: argparse.Namespace) -> None:
        super().__init__("parsed")
        self.namespace = namespace


class _ParseOnly(OneLineParser):
    """rl-zoo3's train parser that ends ``train()`` with what it parsed, before anything runs."""

    def parse_args(self, args: Any = None, namespace: Any = None) -> argparse.Namespace:  # type: ignore[override]
        raise _Parsed(super().parse_args(args, namespace))


def parse_train_arguments(argv: Sequence[str], prog: str) -> argparse.Namespace:
    """rl-zoo3's parsed ``train`` options of ``argv``, from its own parser (``train()`` builds it and
    stops as it parses: nothing else of it runs); a bad option is one ``ValueError`` line."""
    try:
        run_zoo_command("train", argv, prog, parser=_ParseOnly)
    except _Parsed as parsed:
        return parsed.namespace
    raise RuntimeError("rl-zoo3's train() did not parse its arguments")


def zoo_help(command: str, prog: str) -> str:
    """rl-zoo3's own ``--help`` of ``command``."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        run_zoo_command(command, ["--help"], prog)
    return out.getvalue()
