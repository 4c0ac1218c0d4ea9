"""Checks of a train.py run's inputs, all before any env or model is built.

Each error is one ``ValueError`` line naming the parameter, its value (and where it was set) and what
is allowed. Hyperparameters are checked per algorithm:

* the key must be a constructor argument of the algorithm (or a key rl-zoo3 consumes itself,
  :data:`sb3_alix.zoo.ZOO_KEYS`); ``policy_kwargs`` keys must be arguments of the policy's
  constructor and ``encoder_kwargs`` keys of :class:`~sb3_alix.extractors.ALIXCnn`'s;
* the value's type must match the constructor's annotation (``int``, ``float``, ``bool``, unions,
  ``tuple[int, str]``, ``type[...]``, ...): ``batch_size: 2.5`` and ``batch_size: '32'`` are refused;
* numbers must lie in :data:`RANGES` (the one table of ranges: signatures carry no bounds), strings in
  :data:`CHOICES`, schedules must parse;
* cross-checks: ``batch_size <= buffer_size``, ``learning_starts`` < the run's total steps,
  ``v_min < v_max``.

Env kwargs (``--env-kwargs``, a config's ``env_kwargs``) are checked the same way against the env's own
constructor (:func:`check_env_kwargs`), without building it.
"""

from __future__ import annotations

import collections.abc
import difflib
import inspect
import sys
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import TrainFrequencyUnit

from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.envs.registration import action_space_type, frame_shape
from sb3_alix.extractors import ARCHITECTURES, REGULARIZERS, ALIXCnn
from sb3_alix.fast_path import PRECISIONS
from sb3_alix.layers import PRESETS
from sb3_alix.schedules import parse_schedule
from sb3_alix.td3_alix.policies import Q_HEAD_GAINS, Q_HEAD_LAYOUTS
from sb3_alix.zoo import ALGORITHMS, ZOO_EVALUATED, ZOO_KEYS


@dataclass(frozen=True)
class Bounds:
    """An interval of numbers, plus ``also``: single values allowed outside it (meaning ``note``)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    also: tuple[int, ...] = ()
    note: str = ""

    def allows(self, value: float) -> bool:
        if value in self.also:
            return True
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (self.high is not None and (value > self.high or (self.high_open and value == self.high)))

    def __str__(self) -> str:
        if self.low is not None and self.high is not None:
            text = f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        elif self.low is not None:
            text = f"{'>' if self.low_open else '>='} {self.low:g}"
        else:
            text = f"{'<' if self.high_open else '<='} {self.high:g}"
        if self.also:
            text += f", or {' or '.join(map(str, self.also))} ({self.note})"
        return text


AT_LEAST_0 = Bounds(0)
AT_LEAST_1 = Bounds(1)
POSITIVE = Bounds(0, low_open=True)
UNIT = Bounds(0, 1)

# bounds of every numeric hyperparameter, whichever constructor takes it
RANGES: dict[str, Bounds] = {
    "n_timesteps": AT_LEAST_1,
    "n_envs": AT_LEAST_1,
    "frame_stack": AT_LEAST_1,
    "learning_rate": POSITIVE,
    "adam_eps": POSITIVE,
    "buffer_size": AT_LEAST_1,
    "learning_starts": AT_LEAST_0,
    "batch_size": AT_LEAST_1,
    "tau": Bounds(0, 1, low_open=True),
    "gamma": UNIT,
    "train_freq": AT_LEAST_1,
    "gradient_steps": Bounds(1, also=(-1,), note="as many as the env steps collected"),
    "target_update_interval": AT_LEAST_1,
    "n_steps": AT_LEAST_1,
    "obs_frame_stack": AT_LEAST_1,
    "std_clip": POSITIVE,
    "max_grad_norm": POSITIVE,
    "per_alpha": UNIT,
    "per_beta0": UNIT,
    "exploration_fraction": UNIT,
    "exploration_initial_eps": UNIT,
    "exploration_final_eps": UNIT,
    "stats_window_size": AT_LEAST_1,
    "features_dim": AT_LEAST_1,
    "hidden_dim": AT_LEAST_1,
    "n_atoms": Bounds(2),
    "sigma0": AT_LEAST_0,
    "lix_shift": AT_LEAST_0,
    "shift_pad": AT_LEAST_0,
    "min_episode_length": AT_LEAST_1,
    "alpha": AT_LEAST_0,
    "beta": UNIT,
    "priority_eps": POSITIVE,
    # env kwargs
    "image_size": AT_LEAST_1,
    "action_repeat": AT_LEAST_1,
    "frame_skip": AT_LEAST_1,
    "screen_size": AT_LEAST_1,
    "noop_max": AT_LEAST_0,
    "repeat_action_probability": UNIT,
    "max_episode_frames": AT_LEAST_1,
    "episode_length": AT_LEAST_1,
    "time_limit": POSITIVE,
    "max_episode_steps": AT_LEAST_1,
}
# the strings some arguments take, from the modules that define them
CHOICES: dict[str, tuple[str, ...]] = {
    "regularizer": REGULARIZERS,
    "arch": tuple(ARCHITECTURES),
    "preset": tuple(PRESETS),
    "precision": PRECISIONS,
    "q_heads": Q_HEAD_LAYOUTS,
    "q_head_init": tuple(Q_HEAD_GAINS),
    "render_mode": ("rgb_array",),
}
# schedules given as strings, checked by their parser
SCHEDULES: dict[str, Callable[[Any], Any]] = {"std_schedule": parse_schedule}
# nested kwargs and the constructor they go to (policy_kwargs: the algorithm's policy)
NESTED: dict[str, type] = {"encoder_kwargs": ALIXCnn}
# gym.make's own keyword arguments, accepted beside the env constructor's
GYM_MAKE_KWARGS = {"max_episode_steps": int | None, "disable_env_checker": bool | None}
# constructor arguments that are not hyperparameters (the experiment sets them)
NOT_HYPERPARAMETERS = {
    "self",
    "env",
    "_init_setup_model",
    "tensorboard_log",
    "verbose",
    "seed",
    "device",
    "observation_space",
    "action_space",
    "lr_schedule",
}


def check_algo(algo: str) -> type[BaseAlgorithm]:
    """The class of algorithm key ``algo``; an unknown key names the closest ones."""
    if algo in ALGORITHMS:
        return ALGORITHMS[algo]
    close = difflib.get_close_matches(algo, ALGORITHMS, n=3)
    hint = f" Did you mean {', '.join(close)}?" if close else ""
    raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGORITHMS)}.{hint}")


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


# ---------------------------------------------------------------- types from annotations
def _annotations(target: Callable) -> dict[str, Any]:
    """``{argument: annotation}`` of ``target``'s signature, string annotations evaluated in its module
    (one that can't be evaluated, e.g. a name imported only for type checkers, is left unchecked)."""
    function = target.__init__ if isinstance(target, type) else target
    module_globals = vars(sys.modules[function.__module__])
    hints = {}
    for name, parameter in inspect.signature(function).parameters.items():
        if name in NOT_HYPERPARAMETERS or parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        annotation = parameter.annotation
        if isinstance(annotation, str):
            try:
                annotation = eval(annotation, module_globals)  # noqa: S307 (the module's own annotation)
            except Exception:  # noqa: BLE001
                annotation = Any
        hints[name] = Any if annotation is inspect.Parameter.empty else annotation
    return hints


def matches(value: Any, annotation: Any) -> bool:
    """Whether ``value`` has the type ``annotation`` describes (bool is not an int here)."""
    if annotation is Any:
        return True
    if annotation is None or annotation is type(None):
        return value is None
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(matches(value, arg) for arg in args)
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(matches(v, args[0]) for v in value)
        return len(value) == len(args) and all(matches(v, a) for v, a in zip(value, args, strict=True))
    if origin is dict:
        return isinstance(value, dict) and (
            not args or all(matches(k, args[0]) and matches(v, args[1]) for k, v in value.items())
        )
    if origin is list:
        return isinstance(value, list) and (not args or all(matches(v, args[0]) for v in value))
    if origin is type:
        return isinstance(value, type) and (
            not args or not isinstance(args[0], type) or issubclass(value, args[0])
        )
    if origin is collections.abc.Callable or annotation is collections.abc.Callable:
        return callable(value)
    if isinstance(annotation, type):
        return isinstance(value, annotation)
    return True  # a form this checker does not read


def describe(annotation: Any) -> str:
    """``annotation`` in words, e.g. ``int | tuple[int, str]`` -> ``an int or a tuple (int, str)``."""
    if annotation is None or annotation is type(None):
        return "None"
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe(arg) for arg in args)
    names = {bool: "a bool (True/False)", int: "an int", float: "a number", str: "a string (quoted)"}
    if annotation in names:
        return names[annotation]
    if origin is tuple:
        return f"a tuple ({', '.join(getattr(a, '__name__', str(a)) for a in args)})"
    if origin is dict or annotation is dict:
        return "a dict"
    if origin is list or annotation is list:
        return "a list"
    if origin is type:
        return f"a subclass of {getattr(args[0], '__name__', args[0])}" if args else "a class"
    if origin is collections.abc.Callable or annotation is collections.abc.Callable:
        return "a schedule (callable)"
    if annotation is th.device:
        return "a torch.device"
    return getattr(annotation, "__name__", str(annotation))


def _allowed(name: str, annotation: Any) -> str:
    text = describe(annotation)
    if name in RANGES:
        text += f" {RANGES[name]}" if annotation in (int, float) else f" (numbers {RANGES[name]})"
    if name in CHOICES:
        text = f"one of {', '.join(map(repr, CHOICES[name]))}" + (
            " or None" if matches(None, annotation) else ""
        )
    return text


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


def _check_value(name: str, value: Any, annotation: Any, where: str, prefix: str = "") -> Any:
    """``value`` checked against ``annotation``, :data:`RANGES` and :data:`CHOICES`; returns it, with
    rl-zoo3's string forms (schedules ``lin_<x>``, ``train_freq`` lists) accepted as rl-zoo3 reads them."""
    label = f"{prefix}{name}"

    def fail(problem: str | None = None) -> ValueError:
        return ValueError(f"{label} = {value!r}{where}: {problem or 'must be ' + _allowed(name, annotation)}")

    if name in SCHEDULES and isinstance(value, str):
        try:
            SCHEDULES[name](value)
        except ValueError as error:
            raise fail(str(error)) from None
        return value
    if isinstance(value, str) and not matches(value, annotation) and matches(lambda p: p, annotation):
        from rl_zoo3.exp_manager import ExperimentManager  # rl-zoo3's schedule strings, e.g. lin_0.001

        try:
            converted = ExperimentManager._preprocess_schedules({name: value})[name]
        except (ValueError, TypeError):
            raise fail(f"must be {_allowed(name, annotation)}, or rl-zoo3's 'lin_<initial value>'") from None
        if isinstance(converted, str):
            raise fail()
        return value
    if name == "train_freq" and isinstance(value, list):
        value = tuple(value)  # rl-zoo3 turns YAML lists into tuples
    if not matches(value, annotation):
        raise fail()
    if name == "train_freq" and isinstance(value, tuple):
        units = [unit.value for unit in TrainFrequencyUnit]
        if value[1] not in units or not RANGES[name].allows(value[0]):
            raise fail(f"must be an int {RANGES[name]} or (int {RANGES[name]}, one of {units})")
    elif isinstance(value, (int, float)) and not isinstance(value, bool) and name in RANGES:
        if not RANGES[name].allows(value):
            raise fail(f"must be {RANGES[name]} ({describe(annotation)})")
    elif isinstance(value, str) and name in CHOICES and value not in CHOICES[name]:
        raise fail()
    return value


def _check_kwargs(
    target: Callable,
    kwargs: dict[str, Any],
    owner: str,
    where: str,
    prefix: str = "",
    annotations: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``kwargs`` of ``target`` checked by name (close names suggested) and value; ``annotations``:
    the names and types allowed, if not ``target``'s signature."""
    annotations = _annotations(target) if annotations is None else annotations
    checked = {}
    for name, value in kwargs.items():
        if name not in annotations:
            close = difflib.get_close_matches(name, annotations, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else f"; valid: {', '.join(annotations)}"
            raise ValueError(f"unknown {prefix or 'hyperparameter '}{name!r} for {owner}{where}{hint}")
        value = _check_value(name, value, annotations[name], where, prefix)
        if name in NESTED and isinstance(value, dict):
            value = _check_kwargs(NESTED[name], value, NESTED[name].__name__, where, f"{prefix}{name}.")
        checked[name] = value
    return checked


def _policy_class(algo_cls: type[BaseAlgorithm], policy: Any, where: str) -> type:
    if isinstance(policy, type):
        return policy
    if policy in algo_cls.policy_aliases:
        return algo_cls.policy_aliases[policy]
    if isinstance(policy, str) and "." in policy:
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
    """Check every hyperparameter of a run of ``algo_cls`` and return them with the strings rl-zoo3
    evaluates (:data:`~sb3_alix.zoo.ZOO_EVALUATED`) evaluated. ``total_steps``: the run's budget (-n),
    if not ``hyperparams["n_timesteps"]``; ``sources``: where each key was set, for the messages."""
    sources = sources or {}
    where = {key: f" ({source})" if source else "" for key, source in sources.items()}
    annotations = _annotations(algo_cls)
    unknown = [key for key in hyperparams if key not in annotations and key not in ZOO_KEYS]
    if unknown:
        key = unknown[0]
        close = difflib.get_close_matches(key, [*annotations, *ZOO_KEYS], n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown hyperparameter {key!r} for {algo_cls.__name__}{where.get(key, '')}{hint}")
    checked: dict[str, Any] = {}
    for key, value in hyperparams.items():
        at = where.get(key, "")
        if key in ZOO_EVALUATED and isinstance(value, str):
            value = _zoo_eval(key, value, at)
        if key == "policy":
            checked[key] = value
        elif key != "policy_kwargs":  # checked below, against the policy's constructor
            checked[key] = _check_value(key, value, ZOO_KEYS.get(key, annotations.get(key)), at)
    defaults = _defaults(algo_cls)
    policy_cls = _policy_class(
        algo_cls, hyperparams.get("policy", defaults["policy"]), where.get("policy", "")
    )
    if "policy_kwargs" in hyperparams:
        at = where.get("policy_kwargs", "")
        kwargs = hyperparams["policy_kwargs"]
        if isinstance(kwargs, str):
            kwargs = _zoo_eval("policy_kwargs", kwargs, at)
        kwargs = _check_value("policy_kwargs", kwargs, annotations["policy_kwargs"], at)
        if kwargs is not None:
            kwargs = _check_kwargs(policy_cls, kwargs, policy_cls.__name__, at, "policy_kwargs.")
        checked["policy_kwargs"] = kwargs
    if checked.get("replay_buffer_kwargs"):
        checked["replay_buffer_kwargs"] = _check_buffer_kwargs(
            {**defaults, **checked}, where.get("replay_buffer_kwargs", "")
        )
    where = {key: f" ({algo_cls.__name__}'s default)" for key in defaults} | where
    _cross_check({**defaults, **checked}, _defaults(policy_cls), total_steps, where)
    return checked


# replay buffer arguments SB3's ``_setup_model`` passes itself
SB3_BUFFER_ARGUMENTS = {"buffer_size", "n_envs", "optimize_memory_usage"}


def _check_buffer_kwargs(hyperparams: dict[str, Any], where: str) -> dict[str, Any]:
    """``replay_buffer_kwargs`` checked against the buffer the run will build: ``replay_buffer_class``,
    else our agents' frame replay (prioritised with DQNALIX's ``prioritized_replay``)."""
    buffer_cls = hyperparams.get("replay_buffer_class") or (
        PrioritizedFrameStackNStepReplayBuffer
        if hyperparams.get("prioritized_replay")
        else FrameStackNStepReplayBuffer
    )
    annotations = {}
    for cls in reversed(buffer_cls.__mro__):  # a subclass's **kwargs reach its bases' arguments
        if "__init__" in vars(cls) and cls is not object:
            annotations.update(_annotations(cls))
    annotations = {k: v for k, v in annotations.items() if k not in SB3_BUFFER_ARGUMENTS}
    return _check_kwargs(
        buffer_cls,
        hyperparams["replay_buffer_kwargs"],
        buffer_cls.__name__,
        where,
        "replay_buffer_kwargs.",
        annotations,
    )


def check_env_kwargs(
    env_id: str, kwargs: dict[str, Any], where: str = "", option: str = "env_kwargs"
) -> None:
    """``kwargs`` for ``gym.make(env_id, **kwargs)`` checked against the env constructor's signature
    (names, types, :data:`RANGES`) without building the env; the kwargs its id sets (``domain``,
    ``game``, ...) are not overridable. A constructor taking ``**kwargs`` is checked only by its named
    arguments' types."""
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(env_id)
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    annotations = {k: v for k, v in _annotations(creator).items() if k not in spec.kwargs}
    function = creator.__init__ if isinstance(creator, type) else creator
    open_ended = any(p.kind is p.VAR_KEYWORD for p in inspect.signature(function).parameters.values())
    fixed = [key for key in kwargs if key in spec.kwargs]
    if fixed:
        raise ValueError(
            f"{option}.{fixed[0]} = {kwargs[fixed[0]]!r}{where}: set by the env id {env_id} "
            f"({fixed[0]}={spec.kwargs[fixed[0]]!r}); choose another id instead"
        )
    allowed = {**annotations, **GYM_MAKE_KWARGS}
    if open_ended:
        kwargs = {k: v for k, v in kwargs.items() if k in allowed}
    _check_kwargs(creator, kwargs, env_id, where, f"{option}.", allowed)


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
    buffer_size = {**_defaults(algo_cls), **hyperparams}.get("buffer_size")
    if shape is None or buffer_size is None:
        return
    needed, available = buffer_size * math.prod(shape), psutil.virtual_memory().available
    if needed > available:
        raise ValueError(
            f"buffer_size = {buffer_size}{where}: the replay needs at least {needed / 1e9:.1f} GB "
            f"({buffer_size} frames of {shape} uint8) but {available / 1e9:.1f} GB are available; "
            f"buffer_size must be <= {available // math.prod(shape)} here"
        )


def _defaults(algo_cls: type[BaseAlgorithm]) -> dict[str, Any]:
    return {
        name: p.default
        for name, p in inspect.signature(algo_cls.__init__).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


def _cross_check(
    hyperparams: dict[str, Any],
    policy_defaults: dict[str, Any],
    total_steps: int | None,
    where: dict[str, str],
) -> None:
    """``hyperparams``: the run's, constructor defaults included."""
    batch, buffer = hyperparams.get("batch_size"), hyperparams.get("buffer_size")
    if batch is not None and buffer is not None and batch > buffer:
        raise ValueError(
            f"batch_size = {batch}{where.get('batch_size', '')} is larger than buffer_size = {buffer}"
            f"{where.get('buffer_size', '')}: batch_size must be <= buffer_size"
        )
    total = total_steps if total_steps is not None else hyperparams.get("n_timesteps")
    starts = hyperparams.get("learning_starts")
    if total is not None and starts is not None and starts >= total:
        raise ValueError(
            f"learning_starts = {starts}{where.get('learning_starts', '')} is not below the run's {int(total)} "
            "total steps (-n / n_timesteps): the agent would never learn; learning_starts must be < the total"
        )
    policy_kwargs = {**policy_defaults, **(hyperparams.get("policy_kwargs") or {})}
    if "v_min" in policy_kwargs and not policy_kwargs["v_min"] < policy_kwargs["v_max"]:
        raise ValueError(
            f"policy_kwargs.v_min = {policy_kwargs['v_min']} and v_max = {policy_kwargs['v_max']}"
            f"{where.get('policy_kwargs', '')}: need v_min < v_max"
        )
