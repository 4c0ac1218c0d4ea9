"""rl-zoo3 integration: our algorithm keys, their Optuna samplers and configs, and what rl-zoo3's
ExperimentManager does with hyperparameters itself (the checks are in :mod:`sb3_alix.runs.validation`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.dqn_alix import DQNALIX

# the per-key configs, package data (the checkout's root zoo_configs/ links here)
CONFIG_DIR = Path(__file__).resolve().parents[1] / "zoo_configs"

# keys rl-zoo3's ExperimentManager consumes itself before building the model, with the types it reads
# (wrappers and callbacks: a class path, or a list / dict of them with their kwargs). Its action noise
# keys are left out: our algorithms take no ``action_noise``.
_WRAPPERS = str | list | dict | None
ZOO_KEYS: dict[str, Any] = {
    "n_timesteps": int | float,
    "n_envs": int,
    "normalize": bool | str | dict,
    "frame_stack": int,
    "env_wrapper": _WRAPPERS,
    "vec_env_wrapper": _WRAPPERS,
    "callback": _WRAPPERS,
    "monitor_kwargs": dict | str,
    "env_kwargs": dict,
}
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


def register_with_rl_zoo() -> None:
    """Add our algorithms to rl-zoo3's (shared) registries; harmless to call twice."""
    from rl_zoo3 import hyperparams_opt, utils

    utils.ALGOS.update(ALGORITHMS)
    hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)
    hyperparams_opt.HYPERPARAMS_CONVERTER.update({key: dict for key in ALGORITHMS})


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
