"""Checks of a train.py run's inputs that only the command line knows, all before any env or model is built.

The hyperparameters are checked by the algorithm's own constructor, run with no env (it builds nothing
then; its checks reach into the policy, the encoder and the replay buffer: the checks a Python user
gets); here only what is the command line's: rl-zoo3's options and keys, the string forms rl-zoo3 reads
(strings it evaluates, ``lin_<x>`` schedules, YAML lists for ``train_freq``, class paths for ``policy``),
``learning_starts`` against the run's budget, the replay's memory, and env kwargs, checked by the env's
own checks without building it. Each refusal is a :class:`~sb3_alix.checks.BadArgument` saying where the
value was set.
"""

from __future__ import annotations

import difflib
import inspect
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.buffers import FrameStackNStepReplayBuffer
from sb3_alix.checks import MAX_SEED, BadArgument, check_kwargs, is_bool, is_int, require
from sb3_alix.commands import OneLineParser
from sb3_alix.envs.registration import action_space_type, frame_shape
from sb3_alix.runs.zoo import TRAIN_OPTIONS, ZOO_EVALUATED, ZOO_KEYS


class CheckedTrainParser(OneLineParser):
    """rl-zoo3's ``train`` parser (built as ours through :func:`~sb3_alix.runs.zoo.run_zoo_command`) that
    refuses an out-of-range option as it parses (:func:`check_zoo_options`): before rl-zoo3 seeds, draws a
    seed or starts W&B with it."""

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:  # type: ignore[override]
        parsed = super().parse_args(args, namespace)
        check_zoo_options(parsed)
        return parsed


def check_zoo_options(args: Any) -> None:
    """rl-zoo3's parsed train options (``args``) that it takes whatever their value; named by their flag."""

    def flag(dest: str) -> str:
        return TRAIN_OPTIONS[dest][-1]

    for dest, also in {"n_timesteps": "the config's", "num_threads": "torch's default"}.items():
        value = getattr(args, dest)
        require(value >= 1 or value == -1, flag(dest), value, f"an int >= 1, or -1 ({also})")
    require(
        args.log_interval >= 1 or args.log_interval in (-1, -2),
        flag("log_interval"),
        args.log_interval,
        "an int >= 1, or -1 (the algorithm's default) or -2 (none)",
    )
    for dest in ("eval_freq", "save_freq"):
        value = getattr(args, dest)
        require(value >= 1 or value == -1, flag(dest), value, "an int >= 1, or -1 (none)")
    for dest in ("eval_episodes", "n_eval_envs", "n_trials", "max_total_trials", "n_jobs", "n_evaluations"):
        value = getattr(args, dest)
        require(value is None or value >= 1, flag(dest), value, "an int >= 1")
    for dest in ("n_startup_trials", "trial_id"):
        value = getattr(args, dest)
        require(value is None or value >= 0, flag(dest), value, "an int >= 0")
    require(
        0 <= args.seed <= MAX_SEED or args.seed == -1,
        flag("seed"),
        args.seed,
        f"an int in [0, {MAX_SEED}], or -1 (drawn)",
    )
    require(0 <= args.verbose <= 2, flag("verbose"), args.verbose, "0, 1 or 2")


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
        raise BadArgument(
            "--env",
            env_id,
            f"an env with a {needed.__name__} action space for {algo_cls.__name__} (it has a {family.__name__} "
            f"one; algorithms for it: {', '.join(fits) or 'none here'})",
        )


def _zoo_value(name: str, value: Any) -> Any:
    """``value`` as rl-zoo3 hands it to the constructor: strings it evaluates evaluated (in its
    ExperimentManager's namespace), YAML lists of ``train_freq`` as tuples, a ``policy`` class path
    imported, a ``lin_<x>`` schedule string as its schedule."""
    from rl_zoo3 import exp_manager

    if name in ZOO_EVALUATED and isinstance(value, str):
        try:
            return eval(value, vars(exp_manager))  # noqa: S307 (rl-zoo3's config convention)
        except Exception as error:  # noqa: BLE001
            raise BadArgument(name, value, f"a Python expression ({type(error).__name__}: {error})") from None
    if name == "train_freq" and isinstance(value, list):
        return tuple(value)
    if name == "policy" and isinstance(value, str) and "." in value:
        from rl_zoo3.utils import get_class_by_name

        try:
            return get_class_by_name(value)
        except (ImportError, AttributeError, ValueError) as error:
            raise BadArgument(name, value, f"an importable class path (module.Class): {error}") from None
    if name == "learning_rate" and isinstance(value, str):
        try:
            converted = exp_manager.ExperimentManager._preprocess_schedules({name: value})[name]
        except ValueError:  # lin_<not a number>
            converted = value
        require(
            not isinstance(converted, str), name, value, "a number > 0, or rl-zoo3's 'lin_<initial value>'"
        )
        return converted
    return value


# constructor arguments rl-zoo3's ExperimentManager passes from its own options, beside the hyperparameters
ZOO_PASSES = ("seed", "verbose", "device", "tensorboard_log")


def check_hyperparameters(
    algo_cls: type[BaseAlgorithm],
    hyperparams: dict[str, Any],
    sources: dict[str, str] | None = None,
    total_steps: int | None = None,
    device: str = "auto",
) -> tuple[dict[str, Any], BaseAlgorithm]:
    """Check a run's hyperparameters: names against ``algo_cls``'s signature and rl-zoo3's keys, rl-zoo3's
    keys here, the rest by ``algo_cls``'s constructor (run with no env: it builds nothing), then
    ``learning_starts`` < the run's budget (``total_steps``, -n, else ``n_timesteps``). Returns them with the
    strings rl-zoo3 evaluates evaluated, and the env-less algorithm (its settings, defaults included).
    ``sources``: where each key was set, for the messages."""
    sources, default = sources or {}, f"{algo_cls.__name__}'s default"
    names = [
        name for name in inspect.signature(algo_cls).parameters if name not in ("env", "_init_setup_model")
    ]
    checked: dict[str, Any] = {}
    try:
        for key, value in hyperparams.items():
            if key not in names and key not in ZOO_KEYS:
                close = difflib.get_close_matches(key, [*names, *ZOO_KEYS], n=3)
                hint = f" (did you mean {', '.join(close)}?)" if close else ""
                raise BadArgument(key, value, f"a hyperparameter of {algo_cls.__name__} or rl-zoo3's{hint}")
            if key in ZOO_PASSES:
                raise BadArgument(key, value, f"left out: rl-zoo3 passes it from {TRAIN_OPTIONS[key][-1]}")
            checked[key] = _zoo_value(key, value)
        _check_zoo_keys(checked)
        arguments = {key: value for key, value in checked.items() if key not in ZOO_KEYS}
        unbuilt = algo_cls(env=None, device=device, _init_setup_model=False, **arguments)
    except BadArgument as error:
        raise error.set_in(sources.get(error.name.split(".")[0], default)) from None
    total = total_steps if total_steps is not None else checked.get("n_timesteps")
    starts = unbuilt.learning_starts
    if total is not None and starts >= total:
        raise BadArgument(
            "learning_starts",
            starts,
            f"< the run's {int(total)} total steps (-n / n_timesteps): the agent would never learn",
            sources.get("learning_starts", default),
        )
    return checked, unbuilt


def _check_zoo_keys(hyperparams: dict[str, Any]) -> None:
    """The values of rl-zoo3's own keys that no constructor of ours takes."""
    for key in ("n_timesteps", "n_envs", "frame_stack"):
        if key in hyperparams:
            value = hyperparams[key]
            whole = is_int(value) or (
                key == "n_timesteps" and isinstance(value, float) and value.is_integer()
            )
            require(whole and value >= 1, key, value, "an int >= 1")
    for key in ("env_kwargs", "monitor_kwargs"):
        value = hyperparams.get(key)
        require(value is None or isinstance(value, dict), key, value, "a dict")
    normalize = hyperparams.get("normalize", False)
    require(
        is_bool(normalize) or isinstance(normalize, str | dict),
        "normalize",
        normalize,
        "a bool, a dict or a str",
    )


# gym.make's own keyword arguments, accepted beside the env constructor's
GYM_MAKE_KWARGS = ("max_episode_steps", "disable_env_checker")


def check_env_kwargs(env_id: str, kwargs: Any, where: str = "", option: str = "env_kwargs") -> None:
    """``kwargs`` for ``gym.make(env_id, **kwargs)``, checked without building the env: names against the
    constructor's (the kwargs its id sets, ``domain``, ``game``, ..., are not overridable) and gym.make's
    own, values by the constructor's own checks (its ``check_options``: our envs and the Atari factory).
    Another env's constructor taking ``**kwargs`` is checked by its named arguments only. ``where``: where
    the kwargs were set (``from --env-kwargs``)."""
    from gymnasium.envs.registration import load_env_creator

    try:
        require(isinstance(kwargs, dict), option, kwargs, "a dict of the env's keyword arguments")
        spec = gym.spec(env_id)
        creator = (
            load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
        )
        for key, value in kwargs.items():
            require(
                key not in spec.kwargs,
                f"{option}.{key}",
                value,
                f"left out: set by the env id {env_id} ({key}={spec.kwargs.get(key)!r}); choose another id",
            )
        steps = kwargs.get("max_episode_steps")
        require(
            steps is None or (is_int(steps) and steps >= 1),
            f"{option}.max_episode_steps",
            steps,
            "an int >= 1",
        )
        checker = kwargs.get("disable_env_checker")
        require(
            checker is None or is_bool(checker),
            f"{option}.disable_env_checker",
            checker,
            "a bool (True/False)",
        )
        own = {key: value for key, value in kwargs.items() if key not in GYM_MAKE_KWARGS}
        check = getattr(creator, "check_options", None)
        open_ended = any(p.kind is p.VAR_KEYWORD for p in inspect.signature(creator).parameters.values())
        if check is not None or not open_ended:
            check_kwargs(own, creator, check, option, fixed=spec.kwargs)
    except BadArgument as error:
        raise error.set_in(where) from None


def check_replay_memory(buffer_size: int, env_id: str, env_kwargs: dict[str, Any], where: str) -> None:
    """``buffer_size`` must fit in the memory available now: our frame replay stores at least one frame per
    transition (SB3's ``ReplayBuffer`` two whole observations), so a buffer whose frames alone do not fit
    is refused before anything is built. Envs that are not ours are not checked."""
    import math

    import psutil

    shape = frame_shape(env_id, env_kwargs)
    if shape is None:
        return
    needed = FrameStackNStepReplayBuffer.memory_needed(buffer_size, shape)
    available = psutil.virtual_memory().available
    if needed > available:
        raise BadArgument(
            "buffer_size",
            buffer_size,
            f"<= {available // math.prod(shape)} here: the replay needs at least {needed / 1e9:.1f} GB "
            f"({buffer_size} frames of {shape} uint8) but {available / 1e9:.1f} GB are available",
            where,
        )
