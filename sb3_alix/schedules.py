"""DrQ-v2-style schedules of the agent step: ``"0.2"``, ``"linear(1.0,0.1,500000)"``,
``"step_linear(1.0,0.1,100000,0.05,400000)"``. Steps are SB3 agent steps, not frames.
"""

from __future__ import annotations

import re
from collections.abc import Callable

_CALL = re.compile(r"^\s*(\w+)\s*\((.*)\)\s*$")
FORMS = (
    "a number, 'linear(init, final, duration)' or 'step_linear(init, final1, duration1, final2, duration2)'"
)


def parse_schedule(spec: str | float) -> Callable[[int], float]:
    """Turn a schedule spec into ``f(step) -> value``; a bad spec raises ``ValueError`` naming it."""
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return lambda step, value=float(spec): value
    if not isinstance(spec, str):
        raise ValueError(f"schedule {spec!r} is not {FORMS}")
    try:
        value = float(spec)
        return lambda step: value
    except ValueError:
        pass
    match = _CALL.match(spec)
    if match is None:
        raise ValueError(f"schedule {spec!r} does not parse; expected {FORMS}")
    name, raw_args = match.groups()
    try:
        args = [float(a) for a in raw_args.split(",")]
    except ValueError:
        raise ValueError(f"schedule {spec!r} has a non-numeric argument; expected {FORMS}") from None
    if name == "linear" and len(args) == 3:
        init, final, duration = args
        _check_duration(spec, duration)
        return lambda step: init + (final - init) * min(max(step / duration, 0.0), 1.0)
    if name == "step_linear" and len(args) == 5:
        init, final1, duration1, final2, duration2 = args
        _check_duration(spec, duration1)
        _check_duration(spec, duration2)

        def step_linear(step: int) -> float:
            if step <= duration1:
                return init + (final1 - init) * step / duration1
            return final1 + (final2 - final1) * min((step - duration1) / duration2, 1.0)

        return step_linear
    raise ValueError(f"schedule {spec!r}: unknown form or wrong number of arguments; expected {FORMS}")


def _check_duration(spec: str, duration: float) -> None:
    if duration <= 0:
        raise ValueError(f"schedule {spec!r}: durations must be > 0 agent steps")
