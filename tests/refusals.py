"""A refusal's fields read back from its one line (imported as ``from refusals import ...``), so that a
test of a command's stderr asserts on the parameter, the value and what is allowed, as a test of the
Python API asserts on a :class:`~sb3_alix.checks.BadArgument`'s fields, not on whole sentences."""

from __future__ import annotations

import ast
import dataclasses
from typing import Any

MUST_BE = ": must be "


@dataclasses.dataclass(frozen=True)
class Refusal:
    """What a ``<name> = <value!r>[ (<where>)]: must be <allowed>`` line says. ``value`` is the Python
    value where its repr is a literal, else the repr's text."""

    name: str
    value: Any
    allowed: str
    where: str = ""


def _literal(text: str) -> tuple[bool, Any]:
    try:
        return True, ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return False, text


def refusal_of(line: str, prog: str | None = "train.py") -> Refusal:
    """The fields of the refusal ``line`` (``<prog>: error: `` first, unless ``prog`` is None)."""
    line = line.strip()
    if prog is not None:
        prefix = f"{prog}: error: "
        assert line.startswith(prefix), line
        line = line.removeprefix(prefix)
    assert "\n" not in line, line
    name, equals, rest = line.partition(" = ")
    head, must, allowed = rest.partition(MUST_BE)
    assert equals and must, f"not a refusal line: {line!r}"
    for where_start in _where_starts(head):
        literal, value = _literal(head[:where_start])
        if literal:
            return Refusal(name, value, allowed, head[where_start + 2 : -1])
    literal, value = _literal(head)
    if literal:
        return Refusal(name, value, allowed)
    starts = _where_starts(head)  # a value that is no literal (the repr of an object)
    if starts:
        return Refusal(name, head[: starts[0]], allowed, head[starts[0] + 2 : -1])
    return Refusal(name, head, allowed)


def _where_starts(head: str) -> list[int]:
    """Where a trailing `` (<where>)`` may start in ``head``, nearest the end first: the checks say where
    a value was set as ``from <source>`` or ``<class>'s default``."""
    if not head.endswith(")"):
        return []
    starts, start = [], head.rfind(" (")
    while start > 0:
        where = head[start + 2 : -1]
        if where.startswith("from ") or where.endswith("'s default"):
            starts.append(start)
        start = head.rfind(" (", 0, start)
    return starts
