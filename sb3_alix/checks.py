"""The one message of a bad argument: ``<name> = <value><where>: must be <allowed>``.

Every class and command of the package checks what it consumes, where it consumes it, in plain code::

    check_int("batch_size", batch_size, 1, buffer_size)  # or, for any condition:
    require(is_int(batch_size) and batch_size >= 1, "batch_size", batch_size, "an int >= 1")

A refusal is a :class:`BadArgument`, a ``ValueError`` whose fields name the parameter, the value and
what is allowed. :func:`nested` prefixes the names of the refusals raised inside it (``policy_kwargs.``)
and :meth:`BadArgument.set_in` adds where a value was set (``from -params``), so a front end reports a
nested value by its whole path. :func:`check_kwargs` checks a dict of keyword arguments of a class
before the class is built: names against its constructor, values by its written-out check.
"""

from __future__ import annotations

import contextlib
import difflib
import inspect
import numbers
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

__all__ = [
    "MAX_SEED",
    "BadArgument",
    "check_bool",
    "check_choice",
    "check_int",
    "check_kwargs",
    "check_number",
    "is_bool",
    "is_int",
    "is_number",
    "nested",
    "require",
]

MAX_SEED = 2**32 - 1  # the largest seed numpy takes


class BadArgument(ValueError):
    """A refused argument: ``name`` (its path, e.g. ``policy_kwargs.hidden_dim``), ``value``, ``allowed``
    (what the value must be) and ``where`` (where it was set, e.g. ``from -params``; may be empty)."""

    def __init__(self, name: str, value: Any, allowed: str, where: str = "") -> None:
        self.name, self.value, self.allowed, self.where = name, value, allowed, where
        at = f" ({where})" if where else ""
        super().__init__(f"{name} = {value!r}{at}: must be {allowed}")

    def within(self, prefix: str) -> BadArgument:
        """The same refusal of ``<prefix>.<name>``."""
        return BadArgument(f"{prefix}.{self.name}", self.value, self.allowed, self.where)

    def set_in(self, where: str) -> BadArgument:
        """The same refusal, saying where the value was set (kept if already said)."""
        return BadArgument(self.name, self.value, self.allowed, self.where or where)


def require(ok: bool, name: str, value: Any, allowed: str) -> None:
    """Refuse ``value`` of ``name`` (a :class:`BadArgument`) unless ``ok``."""
    if not ok:
        raise BadArgument(name, value, allowed)


def is_int(value: Any) -> bool:
    """An integer (numpy's included), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A real number (numpy's included), not a bool."""
    return isinstance(value, numbers.Real) and not is_bool(value)


def is_bool(value: Any) -> bool:
    """``True`` or ``False`` (numpy's included)."""
    return isinstance(value, bool | np.bool_)


def check_int(
    name: str, value: Any, low: int | None = None, high: int | None = None, none: bool = False
) -> None:
    """``value``: an int in ``[low, high]`` (a bound ``None``: open), or ``None`` where ``none``."""
    ok = is_int(value) and (low is None or value >= low) and (high is None or value <= high)
    require(ok or (none and value is None), name, value, _within("an int", low, high, none))


def check_number(
    name: str, value: Any, low: float | None = None, high: float | None = None, above: float | None = None
) -> None:
    """``value``: a real number in ``[low, high]``, or above ``above`` (a bound ``None``: open)."""
    ok = is_number(value) and (low is None or value >= low) and (high is None or value <= high)
    require(ok and (above is None or value > above), name, value, _within("a number", low, high, above=above))


def check_bool(name: str, value: Any) -> None:
    require(is_bool(value), name, value, "a bool (True/False)")


def check_choice(name: str, value: Any, choices: Any, none: bool = False) -> None:
    """``value``: one of ``choices`` (strings), or ``None`` where ``none``."""
    listed = ", ".join(map(repr, choices)) + (" or None" if none else "")
    require(value in choices or (none and value is None), name, value, f"one of {listed}")


def _within(kind: str, low: Any, high: Any, none: bool = False, above: Any = None) -> str:
    """``an int >= 1``, ``a number in [0, 1]``, ``a number in (0, 1]``, ``a number > 0``, ``... or None``."""
    if above is not None:
        text = f"{kind} in ({above}, {high}]" if high is not None else f"{kind} > {above}"
    elif low is not None and high is not None:
        text = f"{kind} in [{low}, {high}]"
    elif low is not None or high is not None:
        text = f"{kind} >= {low}" if low is not None else f"{kind} <= {high}"
    else:
        text = kind
    return f"{text}, or None" if none else text


@contextlib.contextmanager
def nested(prefix: str) -> Iterator[None]:
    """Refusals raised inside name their argument under ``prefix`` (``policy_kwargs.encoder_kwargs.arch``)."""
    try:
        yield
    except BadArgument as error:
        raise error.within(prefix) from None


# parameters a builder passes itself, never given in kwargs: spaces, schedules, devices
BUILDER_ARGUMENTS = frozenset({"observation_space", "action_space", "lr_schedule", "device"})


def check_kwargs(
    kwargs: Any,
    constructor: Callable,
    check: Callable | None,
    prefix: str,
    fixed: Mapping[str, Any] | None = None,
) -> None:
    """``kwargs`` of ``constructor`` (a class or a function), checked without calling it: each name must
    be one of its parameters (less ``fixed``, those its caller sets, and the spaces and device its
    builder passes), then ``check`` (its written-out checks; ``None``: names only) gets the arguments it
    takes: ``kwargs``, ``fixed``, else ``constructor``'s defaults. Refusals are named ``<prefix>.<name>``."""
    if not isinstance(kwargs, Mapping):
        raise BadArgument(prefix, kwargs, "a dict of keyword arguments")
    fixed = dict(fixed or {})
    parameters = inspect.signature(constructor).parameters
    keyword = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    names = [
        n
        for n, p in parameters.items()
        if p.kind in keyword and n not in fixed and n not in BUILDER_ARGUMENTS
    ]
    for name, value in kwargs.items():
        if name not in names:
            close = difflib.get_close_matches(name, names, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else f": {', '.join(names)}"
            raise BadArgument(f"{prefix}.{name}", value, f"a parameter of {_name(constructor)}{hint}")
    if check is None:
        return
    defaults = {n: p.default for n, p in parameters.items() if p.default is not p.empty}
    values = {**defaults, **kwargs, **fixed}
    taken = inspect.signature(check).parameters
    if any(p.kind is p.VAR_KEYWORD for p in taken.values()):  # it passes the rest on to a base's check
        taken = {n: None for n in values if n not in BUILDER_ARGUMENTS}
    with nested(prefix):
        check(**{n: values[n] for n in taken if n in values})


def _name(constructor: Callable) -> str:
    return getattr(constructor, "__name__", type(constructor).__name__)
