"""Env snapshots: the episodes in progress of a ``DummyVecEnv``'s envs, captured and put back, so that a
resumed run continues them exactly (:mod:`sb3_alix.runs.checkpoints` keeps them in its checkpoints).

Opt-in, owned by the env families. An env takes part when its innermost env has ``snapshot()`` (a
picklable copy of its episode in progress, or ``None`` when it can't take one) and ``restore(snapshot)``,
and every wrapper above it is named in :data:`SNAPSHOT_ATTRIBUTES` (those gymnasium's ``make`` and SB3
put around any env) or in the innermost env's ``snapshot_wrappers`` (those its family builds it with:
:data:`sb3_alix.envs.atari.SNAPSHOT_ATTRIBUTES`). Ours take part: the ``dmc-*`` suite tasks
(:mod:`sb3_alix.envs.dmc`), ``atari100k-*`` (:mod:`sb3_alix.envs.atari`) and the fixtures. For any other
env, or a wrapper that lacks an attribute its table names, :func:`env_snapshot` returns ``None``: the
resumed run then restarts the episode.

Every owner of a snapshot (this module, the Atari and DMC envs) names the third-party attributes it reads
in one table, ``SNAPSHOT_ATTRIBUTES``; ``tests/test_snapshots.py`` checks each against the live objects,
so a gymnasium, SB3, ale-py or dm_control release that renames one fails there.
"""

from __future__ import annotations

import copy
import csv
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker
from gymnasium.wrappers import TimeLimit as _TimeLimitName
from stable_baselines3.common.monitor import Monitor, ResultsWriter
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecTransposeImage

# gymnasium's own TimeLimit: importing rl-zoo3 rebinds the name to its subclass (``PatchedTimeLimit``),
# which is snapshotted as the class it extends (see :func:`_env_snapshot`)
TimeLimit = next(cls for cls in _TimeLimitName.__mro__ if cls.__module__.startswith("gymnasium."))

SNAPSHOT_ATTRIBUTES: dict[type, tuple[str, ...]] = {
    DummyVecEnv: ("envs", "buf_obs", "_seeds", "_options", "reset_infos"),
    Monitor: (
        "rewards",
        "needs_reset",
        "episode_returns",
        "episode_lengths",
        "episode_times",
        "total_steps",
        "t_start",
        "results_writer",
    ),
    ResultsWriter: ("file_handler", "logger"),
    TimeLimit: ("_elapsed_steps",),
    OrderEnforcing: ("_has_reset",),
    PassiveEnvChecker: (
        "checked_reset",
        "checked_step",
        "checked_render",
        "checked_data_reuse",
        "_previous_data",
    ),
}
"""What this module reads: a wrapper's attributes are copied as they are, but for Monitor's clock (kept as
the time elapsed) and results file (kept as its text, with its ``ResultsWriter``)."""

MONITOR_FILE = ("t_start", "results_writer")
STATELESS_VEC_WRAPPERS: tuple[type, ...] = (VecTransposeImage,)


def readable(obj: Any, attributes: Iterable[str]) -> bool:
    """Whether ``obj`` still has every attribute a snapshot of it reads."""
    return all(hasattr(obj, name) for name in attributes)


def _dummy_vec_env(vec_env: VecEnv) -> DummyVecEnv | None:
    while isinstance(vec_env, VecEnvWrapper):
        if not isinstance(vec_env, STATELESS_VEC_WRAPPERS):
            return None
        vec_env = vec_env.venv
    return vec_env if isinstance(vec_env, DummyVecEnv) else None


def _layers(env: gym.Env) -> list[gym.Env]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def _takes_part(env: gym.Env) -> bool:
    return callable(getattr(env, "snapshot", None)) and callable(getattr(env, "restore", None))


def _wrapper_state(layer: gym.Wrapper, attributes: tuple[str, ...]) -> dict[str, Any] | None:
    if not readable(layer, attributes):
        return None
    state = {name: copy.deepcopy(getattr(layer, name)) for name in attributes if name not in MONITOR_FILE}
    if isinstance(layer, Monitor):
        state["elapsed"] = time.time() - layer.t_start
        writer = layer.results_writer
        if writer is not None:
            if not readable(writer, SNAPSHOT_ATTRIBUTES[ResultsWriter]):
                return None
            writer.file_handler.flush()
            state["csv"] = Path(writer.file_handler.name).read_text()
    return state


def _env_snapshot(env: gym.Env) -> list[Any] | None:
    *wrappers, inner = _layers(env)
    if not _takes_part(inner):
        return None
    tables = {**SNAPSHOT_ATTRIBUTES, **getattr(inner, "snapshot_wrappers", {})}
    states: list[Any] = []
    for layer in wrappers:
        # a subclass counts as the wrapper it extends (rl-zoo3 swaps gymnasium's TimeLimit for one)
        attributes = next((tables[cls] for cls in type(layer).__mro__ if cls in tables), None)
        state = None if attributes is None else _wrapper_state(layer, attributes)
        if state is None:
            return None
        states.append(state)
    inner_state = inner.snapshot()
    return None if inner_state is None else [*states, inner_state]


def env_snapshot(vec_env: VecEnv) -> dict[str, Any] | None:
    """The episodes in progress of every env of a ``DummyVecEnv`` (``None`` if one can't be captured)."""
    dummy = _dummy_vec_env(vec_env)
    if dummy is None or not readable(dummy, SNAPSHOT_ATTRIBUTES[DummyVecEnv]):
        return None
    envs = [_env_snapshot(env) for env in dummy.envs]
    if any(state is None for state in envs):
        return None
    return {
        "envs": envs,
        "buf_obs": {key: value.copy() for key, value in dummy.buf_obs.items()},
        "seeds": list(dummy._seeds),
        "options": list(dummy._options),
        "reset_infos": list(dummy.reset_infos),
    }


def restore_env(vec_env: VecEnv, snapshot: dict[str, Any]) -> None:
    """Put every env back in the episode it was in (and Monitor files back to their rows then)."""
    dummy = _dummy_vec_env(vec_env)
    if dummy is None or len(dummy.envs) != len(snapshot["envs"]):
        raise ValueError("the env does not match the checkpoint's (different kind or number of envs)")
    for env, states in zip(dummy.envs, snapshot["envs"], strict=True):
        layers = _layers(env)
        if len(layers) != len(states):
            raise ValueError(
                f"env wrappers {[type(x).__name__ for x in layers]} differ from the checkpoint's"
            )
        for layer, state in zip(layers[:-1], states[:-1], strict=True):
            state = dict(state)
            if isinstance(layer, Monitor):
                layer.t_start = time.time() - state.pop("elapsed")
                csv_text = state.pop("csv", None)
                if csv_text is not None and layer.results_writer is not None:
                    _rewrite_monitor_file(layer.results_writer, csv_text)
            for name, value in state.items():
                setattr(layer, name, copy.deepcopy(value))
        layers[-1].restore(states[-1])
    for key, value in snapshot["buf_obs"].items():
        dummy.buf_obs[key][:] = value
    dummy._seeds, dummy._options = list(snapshot["seeds"]), list(snapshot["options"])
    dummy.reset_infos = list(snapshot["reset_infos"])


def _rewrite_monitor_file(writer: ResultsWriter, csv_text: str) -> None:
    """The Monitor re-opened its CSV (truncating it): put back the rows of the snapshot, then append."""
    path = writer.file_handler.name
    writer.file_handler.close()
    Path(path).write_text(csv_text)
    writer.file_handler = open(path, "a", newline="\n")  # noqa: SIM115 (the Monitor owns and closes it)
    writer.logger = csv.DictWriter(writer.file_handler, fieldnames=writer.logger.fieldnames)
