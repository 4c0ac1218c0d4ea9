"""rl-zoo3 integration: our algorithm keys, their Optuna samplers, and checks that run before
any model is built (bad algo key, env id, action space or hyperparameter -> a clear error).
"""

from __future__ import annotations

import difflib
import inspect
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix.dqn_alix import DER, DQNALIX
from sb3_alix.envs import check_env_id  # noqa: F401  (re-exported for train.py)
from sb3_alix.schedules import parse_schedule
from sb3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {
    "td3_alix": TD3ALIX,
    "td3_lix": TD3LIX,
    "drqv2": DrQV2,
    "drqv2_adaptive": DrQV2Adaptive,
    "td3_noaug": TD3NoAug,
    "dqn_alix": DQNALIX,
    "der": DER,
}
CONFIG_DIR = Path(__file__).resolve().parent.parent / "zoo_configs"

# keys rl-zoo3's ExperimentManager consumes itself before building the model
ZOO_KEYS = {
    "n_timesteps",
    "n_envs",
    "policy",
    "normalize",
    "frame_stack",
    "env_wrapper",
    "vec_env_wrapper",
    "callback",
    "monitor_kwargs",
    "env_kwargs",
    "noise_type",
    "noise_std",
}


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


def check_algo(algo: str) -> type[BaseAlgorithm]:
    if algo in ALGORITHMS:
        return ALGORITHMS[algo]
    close = difflib.get_close_matches(algo, ALGORITHMS, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGORITHMS)}.{hint}")


def check_action_space(algo_cls: type[BaseAlgorithm], env_id: str) -> None:
    """The env's action space must be one the algorithm handles (checked before anything is trained)."""
    needed = getattr(algo_cls, "action_space_type", None)
    if needed is None:
        return
    env = gym.make(env_id)
    space = env.action_space
    env.close()
    if not isinstance(space, needed):
        fits = [key for key, cls in ALGORITHMS.items() if isinstance(space, cls.action_space_type)]
        raise ValueError(
            f"{algo_cls.__name__} needs a {needed.__name__} action space but {env_id} has {space}; "
            f"algorithms for it: {', '.join(fits) or 'none here'}"
        )


def config_for(config_file: Path, env_id: str) -> dict[str, Any]:
    """The hyperparameters rl-zoo3 will pick for ``env_id`` (its own lookup order)."""
    with open(config_file) as f:
        table = yaml.safe_load(f)
    if env_id in table:
        return dict(table[env_id])
    if "default" in table:
        return dict(table["default"])
    raise ValueError(f"{config_file} has no entry for {env_id!r} and no 'default' entry")


def check_hyperparameters(algo_cls: type[BaseAlgorithm], hyperparams: dict[str, Any]) -> None:
    """Every key must be a constructor argument of ``algo_cls`` or an rl-zoo3 key."""
    valid = set(inspect.signature(algo_cls.__init__).parameters) - {"self", "env", "_init_setup_model"}
    valid |= ZOO_KEYS
    for key in hyperparams:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(f"unknown hyperparameter {key!r} for {algo_cls.__name__}{hint}")
    if "std_schedule" in hyperparams:
        parse_schedule(hyperparams["std_schedule"])
