"""Argument checks that every constructor of this package runs on itself, from Python or train.py.

A class owns its checks: it inherits :class:`CheckedArguments`, declares the ranges (``argument_ranges``),
the string choices (``argument_choices``) and the parsed strings (``argument_parsers``) of the arguments
it defines, and calls :meth:`CheckedArguments.check_arguments` first thing in its constructor. The
declarations of the classes along the MRO are merged, so a subclass states only what it adds. A value is
checked against the constructor's annotation (``int``, ``float``, unions, ``tuple[int, str]``,
``type[...]``, ...; a bool is not an int, a numpy integer is), then against its range, choices or parser.
Each error is one ``ValueError`` line naming the parameter, the value (and where it was set) and what is
allowed. Combinations of arguments are checked by overriding :meth:`CheckedArguments.check_combination`.
A function (an env factory) checks its arguments the same way under :func:`checks_arguments`.
"""

from __future__ import annotations

import collections.abc
import difflib
import functools
import inspect
import numbers
import sys
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import torch as th

__all__ = [
    "AT_LEAST_0",
    "AT_LEAST_1",
    "OPEN_UNIT",
    "POSITIVE",
    "UNIT",
    "Bounds",
    "CheckedArguments",
    "Where",
    "allowed",
    "annotations_of",
    "check_value",
    "checks_arguments",
    "defaults_of",
    "describe",
    "matches",
    "source",
]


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
        low, high = _number(self.low), _number(self.high)
        if self.low is not None and self.high is not None:
            text = f"in {'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"
        elif self.low is not None:
            text = f"{'>' if self.low_open else '>='} {low}"
        else:
            text = f"{'<' if self.high_open else '<='} {high}"
        if self.also:
            text += f", or {' or '.join(map(str, self.also))} ({self.note})"
        return text


def _number(value: float | None) -> str:
    """A bound as written: integers exactly (2**32 - 1 is 4294967295), others in ``:g``."""
    if value is None:
        return ""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


AT_LEAST_0 = Bounds(0)
AT_LEAST_1 = Bounds(1)
POSITIVE = Bounds(0, low_open=True)
UNIT = Bounds(0, 1)
OPEN_UNIT = Bounds(0, 1, low_open=True)  # (0, 1]

# where values were set, for the messages: one text for all (" (from -params)"), or one per argument path
# (``{"batch_size": " (from -params)", "policy_kwargs": " (from the config)"}``; see :func:`source`)
Where = str | Mapping[str, str]

# constructor arguments that are objects of the caller's, not settings (checked by their own users)
NOT_CHECKED = frozenset(
    {"self", "env", "_init_setup_model", "observation_space", "action_space", "lr_schedule", "device"}
)


# ---------------------------------------------------------------- types from annotations
def annotations_of(target: Callable, skip: frozenset[str] = NOT_CHECKED) -> dict[str, Any]:
    """``{argument: annotation}`` of ``target``'s signature (a class: its ``__init__``, and its bases'
    as far as it forwards ``**kwargs`` to them), string annotations evaluated in their module (one that
    can't be, e.g. a name imported only for type checkers, is left unchecked); ``skip``: names left out,
    with a class's ``withheld_arguments`` (a base's arguments it sets itself)."""
    hints: dict[str, Any] = {}
    for function in reversed(_forwarding_chain(target)):  # the most derived signature wins
        hints.update(_signature_hints(function, skip))
    for name in getattr(target, "withheld_arguments", ()):
        hints.pop(name, None)
    return hints


def _forwarding_chain(target: Callable) -> list[Callable]:
    """``target`` (a class: its ``__init__``), then the bases' ``__init__`` it reaches through ``**kwargs``."""
    if not isinstance(target, type):
        return [target]
    chain = []
    for klass in target.__mro__:
        if "__init__" not in vars(klass) or klass is object:
            continue
        chain.append(klass.__init__)
        kinds = [p.kind for p in inspect.signature(klass.__init__).parameters.values()]
        if inspect.Parameter.VAR_KEYWORD not in kinds:
            break
    return chain


def _signature_hints(function: Callable, skip: frozenset[str]) -> dict[str, Any]:
    module = sys.modules.get(function.__module__)
    module_globals = vars(module) if module is not None else {}
    hints = {}
    for name, parameter in inspect.signature(function).parameters.items():
        if name in skip or parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        annotation = parameter.annotation
        if isinstance(annotation, str):
            try:
                annotation = eval(annotation, module_globals)  # noqa: S307 (the module's own annotation)
            except Exception:  # noqa: BLE001
                annotation = Any
        hints[name] = Any if annotation is inspect.Parameter.empty else annotation
    return hints


def defaults_of(target: Callable) -> dict[str, Any]:
    """The defaults of ``target``'s signature (a class: of its ``__init__`` and of the bases it forwards
    ``**kwargs`` to)."""
    defaults: dict[str, Any] = {}
    for function in reversed(_forwarding_chain(target)):
        for name, p in inspect.signature(function).parameters.items():
            if p.default is not inspect.Parameter.empty:
                defaults[name] = p.default
    return defaults


def source(where: Where, path: str) -> str:
    """Where the argument at ``path`` (``batch_size``, ``policy_kwargs.encoder_kwargs.arch``) was set, as a
    message fragment: ``where`` itself if one text, else the entry of the path or of the nearest kwargs
    holding it (a nested argument is set where its ``policy_kwargs`` were)."""
    if isinstance(where, str):
        return where
    while path not in where and "." in path:
        path = path.rpartition(".")[0]
    return where.get(path, "")


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def matches(value: Any, annotation: Any) -> bool:
    """Whether ``value`` has the type ``annotation`` describes (a bool is not an int; numpy numbers are
    numbers)."""
    if annotation is Any:
        return True
    if annotation is None or annotation is type(None):
        return value is None
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(matches(value, arg) for arg in args)
    if annotation is bool:
        return isinstance(value, (bool, _numpy_bool()))
    if annotation is int:
        return _is_int(value)
    if annotation is float:
        return isinstance(value, numbers.Real) and not isinstance(value, (bool, _numpy_bool()))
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


def _numpy_bool() -> type:
    import numpy as np

    return np.bool_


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


def allowed(annotation: Any, bounds: Bounds | None = None, choices: tuple[str, ...] | None = None) -> str:
    """What :func:`check_value` accepts, in words: the numbers of ``annotation`` in ``bounds``, its strings
    among ``choices``, e.g. ``an int >= 1 or a tuple (an int >= 1, one of 'step', 'episode')``."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(allowed(arg, bounds, choices) for arg in args)
    if annotation in (int, float) and bounds is not None:
        return f"{describe(annotation)} {bounds}"
    if annotation is str and choices is not None:
        return f"one of {', '.join(map(repr, choices))}"
    if origin is tuple and Ellipsis not in args and (bounds is not None or choices is not None):
        return f"a tuple ({', '.join(allowed(arg, bounds, choices) for arg in args)})"
    return describe(annotation)


def check_value(
    name: str,
    value: Any,
    annotation: Any,
    bounds: Bounds | None = None,
    choices: tuple[str, ...] | None = None,
    parser: Callable[[str], Any] | None = None,
    where: str = "",
    prefix: str = "",
) -> None:
    """Raise one ``ValueError`` line unless ``value`` has the type of ``annotation`` and lies in
    ``bounds`` (numbers; a ``tuple[int, str]`` such as ``train_freq`` by its int), in ``choices``
    (strings, also a tuple's) or parses with ``parser`` (strings, e.g. a schedule)."""
    label = f"{prefix}{name} = {value!r}{where}"
    if parser is not None and isinstance(value, str):
        try:
            parser(value)
        except ValueError as error:
            raise ValueError(f"{label}: {error}") from None
        return
    if not matches(value, annotation):
        raise ValueError(f"{label}: must be {allowed(annotation, bounds, choices)}")
    number = value[0] if isinstance(value, tuple) and value and _is_int(value[0]) else value
    if bounds is not None and isinstance(number, numbers.Real) and not isinstance(number, bool):
        if not bounds.allows(number):
            raise ValueError(f"{label}: must be {bounds} ({describe(annotation)})")
    strings = [v for v in (value if isinstance(value, tuple) else (value,)) if isinstance(v, str)]
    if choices is not None and any(v not in choices for v in strings):
        raise ValueError(f"{label}: must be {allowed(annotation, bounds, choices)}")


class CheckedArguments:
    """Mixin of a class that checks its constructor's arguments (see the module docstring)."""

    argument_ranges: ClassVar[Mapping[str, Bounds]] = {}
    argument_choices: ClassVar[Mapping[str, tuple[str, ...]]] = {}
    argument_parsers: ClassVar[Mapping[str, Callable[[str], Any]]] = {}
    withheld_arguments: ClassVar[frozenset[str]] = frozenset()  # a base's arguments the class sets itself

    @classmethod
    def _declared(cls, attribute: str) -> dict[str, Any]:
        merged: dict[str, Any] = {}
        for klass in reversed(cls.__mro__):
            merged.update(vars(klass).get(attribute, {}))
        return merged

    @classmethod
    def _signature_owner(cls) -> Callable:
        """What takes the checked arguments: the class itself (a checked function: that function)."""
        return cls

    @classmethod
    def check_arguments(cls, arguments: Mapping[str, Any], where: Where = "", prefix: str = "") -> None:
        """Check ``arguments`` of ``cls``'s constructor by name (unknown ones get the closest names),
        type, range, choices and parser, then their combination with the defaults of the rest
        (:meth:`check_combination`); nothing is built. ``where``: where the values were set (for the
        messages; one text, or one per name, see :func:`source`); ``prefix``: the arguments' path, e.g.
        ``policy_kwargs.``."""
        hints = annotations_of(cls._signature_owner())
        ranges, choices = cls._declared("argument_ranges"), cls._declared("argument_choices")
        parsers = cls._declared("argument_parsers")
        for name, value in arguments.items():
            if name in NOT_CHECKED:
                continue
            at = source(where, f"{prefix}{name}")
            if name not in hints:
                close = difflib.get_close_matches(name, hints, n=3)
                hint = f"; did you mean {', '.join(close)}?" if close else f"; valid: {', '.join(hints)}"
                raise ValueError(f"unknown {prefix or 'argument '}{name!r} for {cls.__name__}{at}{hint}")
            check_value(
                name, value, hints[name], ranges.get(name), choices.get(name), parsers.get(name), at, prefix
            )
        cls.check_combination({**cls.default_arguments(), **arguments}, where, prefix)

    @classmethod
    def allowed_for(cls, name: str) -> str:
        """What argument ``name`` of ``cls``'s constructor accepts, in words (:func:`allowed`)."""
        hint = annotations_of(cls._signature_owner()).get(name, Any)
        return allowed(
            hint, cls._declared("argument_ranges").get(name), cls._declared("argument_choices").get(name)
        )

    @classmethod
    def default_arguments(cls) -> dict[str, Any]:
        """The defaults of ``cls``'s constructor (and of the bases it forwards ``**kwargs`` to)."""
        return defaults_of(cls._signature_owner())

    @classmethod
    def check_combination(cls, arguments: dict[str, Any], where: Where = "", prefix: str = "") -> None:
        """Checks across arguments (``arguments``: every one, defaults filled in) and of nested kwargs
        (their messages name ``source(where, prefix + name)``; nested checks get ``where`` as it is);
        none by default."""

    @staticmethod
    def given(local_variables: Mapping[str, Any], var_keyword: str | None = None) -> dict[str, Any]:
        """A constructor's own arguments from its ``locals()`` taken first thing (``self`` and the
        ``super()`` cell dropped; the entries of its ``**<var_keyword>`` merged in)."""
        drop = ("self", "__class__", var_keyword)
        given = {k: v for k, v in local_variables.items() if k not in drop}
        return {**given, **(local_variables[var_keyword] if var_keyword else {})}


def checks_arguments(
    ranges: Mapping[str, Bounds] | None = None,
    choices: Mapping[str, tuple[str, ...]] | None = None,
    parsers: Mapping[str, Callable[[str], Any]] | None = None,
) -> Callable[[Callable], Callable]:
    """Decorator: the function checks its arguments before it runs, as a :class:`CheckedArguments`
    constructor does, and offers the same ``check_arguments(arguments, where, prefix)`` to check them
    without calling it (e.g. an env factory's kwargs before ``gym.make``)."""

    def decorate(function: Callable) -> Callable:
        checker = type(
            function.__name__,
            (CheckedArguments,),
            {
                "argument_ranges": dict(ranges or {}),
                "argument_choices": dict(choices or {}),
                "argument_parsers": dict(parsers or {}),
                "_signature_owner": classmethod(lambda cls: function),
                "__module__": function.__module__,
            },
        )
        signature = inspect.signature(function)

        @functools.wraps(function)
        def checked(*args: Any, **kwargs: Any) -> Any:
            checker.check_arguments(signature.bind(*args, **kwargs).arguments)
            return function(*args, **kwargs)

        checked.check_arguments = checker.check_arguments  # type: ignore[attr-defined]
        return checked

    return decorate
