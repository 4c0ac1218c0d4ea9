"""Checks of a train.py run's inputs that only the command line knows, all before any env or model is built.

Each error is one ``ValueError`` line naming the parameter, its value (and where it was set) and what
is allowed. The hyperparameters are checked by the algorithm class itself
(:meth:`~sb3_alix.arguments.CheckedArguments.check_arguments`, which goes on into the policy, the
encoder and the replay buffer: the checks a Python user gets); here only what is the command line's:

* the algorithm key, and whether the env's action space fits the algorithm;
* rl-zoo3's own keys (:data:`sb3_alix.runs.zoo.ZOO_KEYS`) and the string forms rl-zoo3 reads: strings it
  evaluates (``policy_kwargs: "dict(hidden_dim=256)"``), ``lin_<x>`` schedules, YAML lists for
  ``train_freq``, class paths for ``policy``;
* ``learning_starts`` < the run's total steps (``-n`` / ``n_timesteps``), and a replay buffer whose
  frames alone fit in the memory available;
* env kwargs (``--env-kwargs``, a config's ``env_kwargs``): names against the env id, values by the
  env's own checks (:func:`check_env_kwargs`), without building it.
"""

from __future__ import annotations

import difflib
import inspect
import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.arguments import (
    AT_LEAST_0,
    AT_LEAST_1,
    Bounds,
    annotations_of,
    check_value,
    defaults_of,
    matches,
)
from sb3_alix.commands import SEED_BOUNDS
from sb3_alix.envs.registration import action_space_type, frame_shape
from sb3_alix.runs.zoo import TRAIN_OPTIONS, ZOO_EVALUATED, ZOO_KEYS

# bounds of rl-zoo3's train options (its parser reads them as ints and takes any), by destination
EVERY = Bounds(1, also=(-1,), note="none")
ZOO_OPTION_RANGES: dict[str, Bounds] = {
    "n_timesteps": Bounds(1, also=(-1,), note="the config's"),
    "num_threads": Bounds(1, also=(-1,), note="torch's default"),
    "log_interval": Bounds(1, also=(-1, -2), note="algorithm's default / none"),
    "eval_freq": EVERY,
    "eval_episodes": AT_LEAST_1,
    "n_eval_envs": AT_LEAST_1,
    "save_freq": EVERY,
    "seed": SEED_BOUNDS,
    "n_trials": AT_LEAST_1,
    "max_total_trials": AT_LEAST_1,
    "n_jobs": AT_LEAST_1,
    "n_startup_trials": AT_LEAST_0,
    "n_evaluations": AT_LEAST_1,
    "trial_id": AT_LEAST_0,
    "verbose": Bounds(0, 2),
}


def check_zoo_options(args: Any) -> None:
    """rl-zoo3's parsed train options (``args``) in :data:`ZOO_OPTION_RANGES`; one line naming the flag."""
    for name, bounds in ZOO_OPTION_RANGES.items():
        value = getattr(args, name)
        if value is not None:
            check_value(TRAIN_OPTIONS[name][-1], value, int, bounds)
    if args.trained_agent and not (
        args.trained_agent.endswith(".zip") and os.path.isfile(args.trained_agent)
    ):
        raise ValueError(f"-i {args.trained_agent}: must be an existing .zip file of a trained agent")


# bounds of rl-zoo3's own keys (no constructor of ours takes them)
ZOO_RANGES: dict[str, Bounds] = {"n_timesteps": AT_LEAST_1, "n_envs": AT_LEAST_1, "frame_stack": AT_LEAST_1}
# gym.make's own keyword arguments, accepted beside the env constructor's, and their bounds
GYM_MAKE_KWARGS = {"max_episode_steps": int | None, "disable_env_checker": bool | None}
GYM_MAKE_RANGES = {"max_episode_steps": AT_LEAST_1}


def check_action_space(algo_cls: type[BaseAlgorithm], env_id: str) -> None:
    """The env's action space must be one the algorithm handles. Our ids are looked up in their
    registration; another gymnasium id is built once to read its space."""
    needed = getattr(algo_cls, "action_space_type", None)
    if needed is None:
        return
    family = action_space_type(env_id)
    if family is None:
        env = gym.make(env_id)
        family = type(env.action_space)
        env.close()
    if not issubclass(family, needed):
        fits = [key for key, cls in ALGORITHMS.items() if issubclass(family, cls.action_space_type)]
        raise ValueError(
            f"{algo_cls.__name__} needs a {needed.__name__} action space but {env_id} has a "
            f"{family.__name__} one; algorithms for it: {', '.join(fits) or 'none here'}"
        )


# ---------------------------------------------------------------- hyperparameters
def _zoo_eval(name: str, value: str, where: str) -> Any:
    """A string rl-zoo3 would evaluate, evaluated the same way (in its ExperimentManager's namespace)."""
    from rl_zoo3 import exp_manager

    try:
        return eval(value, vars(exp_manager))  # noqa: S307 (rl-zoo3's config convention)
    except Exception as error:  # noqa: BLE001
        raise ValueError(
            f"{name} = {value!r}{where}: not a Python expression ({type(error).__name__}: {error})"
        ) from None


def _constructor_value(
    algo_cls: type[BaseAlgorithm], name: str, value: Any, annotation: Any, where: str
) -> Any:
    """``value`` as rl-zoo3 hands it to the constructor: a ``policy`` class path imported, a ``lin_<x>``
    schedule string turned into its schedule."""
    if name == "policy" and isinstance(value, str):
        return _policy_class(algo_cls, value, where)
    if isinstance(value, str) and not matches(value, annotation) and matches(lambda p: p, annotation):
        from rl_zoo3.exp_manager import ExperimentManager  # rl-zoo3's schedule strings, e.g. lin_0.001

        try:
            converted = ExperimentManager._preprocess_schedules({name: value})[name]
        except (ValueError, TypeError):
            converted = value
        if isinstance(converted, str):
            raise ValueError(
                f"{name} = {value!r}{where}: must be {algo_cls.allowed_for(name)}, or rl-zoo3's "
                "'lin_<initial value>'"
            )
        return converted
    return value


def _policy_class(algo_cls: type[BaseAlgorithm], policy: str, where: str) -> type | str:
    """A policy alias as it is, a class path (``module.Class``, rl-zoo3 imports it) as its class."""
    if policy in algo_cls.policy_aliases:
        return policy
    if "." in policy:
        from rl_zoo3.utils import get_class_by_name

        try:
            return get_class_by_name(policy)
        except (ImportError, AttributeError, ValueError) as error:
            raise ValueError(f"policy = {policy!r}{where}: cannot be imported ({error})") from None
    raise ValueError(
        f"policy = {policy!r}{where}: must be one of {', '.join(map(repr, algo_cls.policy_aliases))} "
        "or a class path (module.Class)"
    )


def check_hyperparameters(
    algo_cls: type[BaseAlgorithm],
    hyperparams: dict[str, Any],
    total_steps: int | None = None,
    sources: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Check every hyperparameter of a run of ``algo_cls`` (by ``algo_cls.check_arguments``, rl-zoo3's
    keys and string forms here) and return them with the strings rl-zoo3 evaluates
    (:data:`~sb3_alix.runs.zoo.ZOO_EVALUATED`) evaluated and ``train_freq`` lists as tuples. ``total_steps``:
    the run's budget (-n), if not ``hyperparams["n_timesteps"]``; ``sources``: where each key was set."""
    where = {key: f" ({source})" for key, source in (sources or {}).items() if source}
    annotations = annotations_of(algo_cls)
    unknown = [key for key in hyperparams if key not in annotations and key not in ZOO_KEYS]
    if unknown:
        key = unknown[0]
        close = difflib.get_close_matches(key, [*annotations, *ZOO_KEYS], n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown hyperparameter {key!r} for {algo_cls.__name__}{where.get(key, '')}{hint}")
    checked: dict[str, Any] = {}
    arguments: dict[str, Any] = {}
    for key, value in hyperparams.items():
        at = where.get(key, "")
        if key in ZOO_EVALUATED and isinstance(value, str):
            value = _zoo_eval(key, value, at)
        if key == "train_freq" and isinstance(value, list):
            value = tuple(value)  # rl-zoo3 turns YAML lists into tuples
        checked[key] = value
        if key in ZOO_KEYS:
            check_value(key, value, ZOO_KEYS[key], ZOO_RANGES.get(key), where=at)
        else:
            arguments[key] = _constructor_value(algo_cls, key, value, annotations[key], at)
    defaults = defaults_of(algo_cls)
    labels = {key: f" ({algo_cls.__name__}'s default)" for key in defaults if key not in hyperparams} | where
    algo_cls.check_arguments(arguments, labels)
    _check_learning_starts({**defaults, **checked}, total_steps, labels)
    return checked


def _check_learning_starts(
    hyperparams: dict[str, Any], total_steps: int | None, where: dict[str, str]
) -> None:
    """``hyperparams``: the run's, constructor defaults included."""
    total = total_steps if total_steps is not None else hyperparams.get("n_timesteps")
    starts = hyperparams.get("learning_starts")
    if total is not None and starts is not None and starts >= total:
        raise ValueError(
            f"learning_starts = {starts}{where.get('learning_starts', '')} is not below the run's {int(total)} "
            "total steps (-n / n_timesteps): the agent would never learn; learning_starts must be < the total"
        )


def check_env_kwargs(
    env_id: str, kwargs: dict[str, Any], where: str = "", option: str = "env_kwargs"
) -> None:
    """``kwargs`` for ``gym.make(env_id, **kwargs)`` checked without building the env: names against the
    constructor's signature (the kwargs its id sets, ``domain``, ``game``, ..., are not overridable) and
    gym.make's own, values by the constructor's own checks (``creator.check_arguments``: our envs and
    the Atari factory), else by their annotations. A constructor taking ``**kwargs`` is checked only by
    its named arguments."""
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(env_id)
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    fixed = [key for key in kwargs if key in spec.kwargs]
    if fixed:
        raise ValueError(
            f"{option}.{fixed[0]} = {kwargs[fixed[0]]!r}{where}: set by the env id {env_id} "
            f"({fixed[0]}={spec.kwargs[fixed[0]]!r}); choose another id instead"
        )
    annotations = {k: v for k, v in annotations_of(creator).items() if k not in spec.kwargs}
    function = creator.__init__ if isinstance(creator, type) else creator
    open_ended = any(p.kind is p.VAR_KEYWORD for p in inspect.signature(function).parameters.values())
    allowed = [*annotations, *GYM_MAKE_KWARGS]
    unknown = [key for key in kwargs if key not in allowed]
    if unknown and not open_ended:
        close = difflib.get_close_matches(unknown[0], allowed, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; valid: {', '.join(allowed)}"
        raise ValueError(f"unknown {option}.{unknown[0]!r} for {env_id}{where}{hint}")
    for key in GYM_MAKE_KWARGS.keys() & kwargs.keys():
        check_value(
            key, kwargs[key], GYM_MAKE_KWARGS[key], GYM_MAKE_RANGES.get(key), where=where, prefix=f"{option}."
        )
    own = {key: value for key, value in kwargs.items() if key in annotations}
    check: Callable | None = getattr(creator, "check_arguments", None)
    if check is not None:
        check(own, where, f"{option}.")
        return
    for key, value in own.items():
        check_value(key, value, annotations[key], where=where, prefix=f"{option}.")


def check_replay_memory(
    algo_cls: type[BaseAlgorithm],
    hyperparams: dict[str, Any],
    env_id: str,
    env_kwargs: dict[str, Any],
    where: str,
) -> None:
    """``buffer_size`` must fit in the memory available now: the replay stores at least one frame per
    transition (our frame replay; SB3's ``ReplayBuffer`` stores two whole observations), so a buffer whose
    frames alone do not fit is refused before anything is built. Envs that are not ours are not checked."""
    import math

    import psutil

    shape = frame_shape(env_id, env_kwargs)
    buffer_size = {**defaults_of(algo_cls), **hyperparams}.get("buffer_size")
    if shape is None or buffer_size is None:
        return
    needed, available = buffer_size * math.prod(shape), psutil.virtual_memory().available
    if needed > available:
        raise ValueError(
            f"buffer_size = {buffer_size}{where}: the replay needs at least {needed / 1e9:.1f} GB "
            f"({buffer_size} frames of {shape} uint8) but {available / 1e9:.1f} GB are available; "
            f"buffer_size must be <= {available // math.prod(shape)} here"
        )
