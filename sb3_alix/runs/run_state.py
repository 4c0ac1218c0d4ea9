"""What a training run holds besides its model and replay buffer, captured and restored for resuming.

A run resumed from a checkpoint continues exactly as the uninterrupted run would when every part below
is restored: the global RNG streams (``random``, NumPy, torch), the episodes in progress in the training
and evaluation envs, the counters and histories of the callbacks (evaluation schedule, ``evaluations``
lists, Monitor episode records). The model's own counters, schedule position and action-space RNG
travel in its ``.zip`` (see :mod:`sb3_alix.runs.checkpoints`).

Envs: a gymnasium env takes part when its innermost env implements ``snapshot() -> dict`` and
``restore(dict)`` (our ``dmc-*`` suite and fixture envs; ``snapshot()`` may return ``None``) or is in
:data:`ENV_SNAPSHOTS` (ALE's ``AtariEnv``, so ``atari100k-*`` too), and every wrapper above it is in
:data:`WRAPPER_STATE`. For any other env (e.g. ``dmc-reach-duplo``) :func:`env_snapshot` returns
``None``: the resumed run resets the env and the replay buffer closes the interrupted episode as
truncated.
"""

from __future__ import annotations

import copy
import csv
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from ale_py.env import AtariEnv
from gymnasium.wrappers import (
    AtariPreprocessing,
    FrameStackObservation,
    OrderEnforcing,
    PassiveEnvChecker,
    TimeLimit,
)
from stable_baselines3.common.atari_wrappers import ClipRewardEnv, EpisodicLifeEnv
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecTransposeImage

# the attributes that hold each wrapper's episode state
WRAPPER_STATE: dict[type, tuple[str, ...]] = {
    Monitor: ("rewards", "needs_reset", "episode_returns", "episode_lengths", "episode_times", "total_steps"),
    TimeLimit: ("_elapsed_steps",),
    OrderEnforcing: ("_has_reset",),
    PassiveEnvChecker: (
        "checked_reset",
        "checked_step",
        "checked_render",
        "checked_data_reuse",
        "_previous_data",
    ),
    FrameStackObservation: ("obs_queue",),
    AtariPreprocessing: ("lives", "game_over", "obs_buffer"),
    EpisodicLifeEnv: ("lives", "was_real_done"),
    ClipRewardEnv: (),
}


def _atari_snapshot(env: AtariEnv) -> dict[str, Any]:
    """The emulator (with ALE's RNG, so sticky actions repeat) and the env's no-op RNG."""
    return {"ale": env.ale.cloneState(include_rng=True), "np_random": env.np_random.bit_generator.state}


def _atari_restore(env: AtariEnv, state: dict[str, Any]) -> None:
    env.ale.restoreState(state["ale"])
    env.np_random.bit_generator.state = state["np_random"]


# snapshot/restore for envs that don't implement them (ours do, as methods)
ENV_SNAPSHOTS: dict[type, tuple[Callable[[Any], Any], Callable[[Any, Any], None]]] = {
    AtariEnv: (_atari_snapshot, _atari_restore)
}


def _inner_snapshot_fns(env: gym.Env) -> tuple[Callable, Callable] | None:
    if callable(getattr(env, "snapshot", None)) and callable(getattr(env, "restore", None)):
        return type(env).snapshot, type(env).restore
    return ENV_SNAPSHOTS.get(type(env))


# VecEnv wrappers that hold no state of their own
STATELESS_VEC_WRAPPERS: tuple[type, ...] = (VecTransposeImage,)
# what EvalCallback keeps between evaluations (its schedule runs on n_calls)
EVAL_CALLBACK_STATE = (
    "evaluations_results",
    "evaluations_timesteps",
    "evaluations_length",
    "evaluations_successes",
    "best_mean_reward",
    "last_mean_reward",
)


def rng_state() -> dict[str, Any]:
    """The global random streams SB3 and torch draw from (replay sampling, noise, augmentation)."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": th.get_rng_state()}
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])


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


def _env_snapshot(env: gym.Env) -> list[Any] | None:
    layers = _layers(env)
    fns = _inner_snapshot_fns(layers[-1])
    if fns is None:
        return None
    states: list[Any] = []
    for layer in layers[:-1]:
        keys = WRAPPER_STATE.get(type(layer))
        if keys is None:
            return None
        state = {key: copy.deepcopy(getattr(layer, key)) for key in keys if hasattr(layer, key)}
        if isinstance(layer, Monitor):
            state["elapsed"] = time.time() - layer.t_start
            if layer.results_writer is not None:
                layer.results_writer.file_handler.flush()
                state["csv"] = Path(layer.results_writer.file_handler.name).read_text()
        states.append(state)
    inner_state = fns[0](layers[-1])
    if inner_state is None:
        return None
    states.append(inner_state)
    return states


def env_snapshot(vec_env: VecEnv) -> dict[str, Any] | None:
    """The episodes in progress of every env of a ``DummyVecEnv`` (``None`` if one can't be captured)."""
    dummy = _dummy_vec_env(vec_env)
    if dummy is None:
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
                    _rewrite_monitor_file(layer, csv_text)
            for key, value in state.items():
                setattr(layer, key, copy.deepcopy(value))
        _inner_snapshot_fns(layers[-1])[1](layers[-1], states[-1])
    for key, value in snapshot["buf_obs"].items():
        dummy.buf_obs[key][:] = value
    dummy._seeds, dummy._options = list(snapshot["seeds"]), list(snapshot["options"])
    dummy.reset_infos = list(snapshot["reset_infos"])


def _rewrite_monitor_file(monitor: Monitor, csv_text: str) -> None:
    """The Monitor re-opened its CSV (truncating it): put back the rows of the checkpoint, then append."""
    writer = monitor.results_writer
    path = writer.file_handler.name
    writer.file_handler.close()
    Path(path).write_text(csv_text)
    writer.file_handler = open(path, "a", newline="\n")  # noqa: SIM115 (the Monitor owns and closes it)
    writer.logger = csv.DictWriter(writer.file_handler, fieldnames=writer.logger.fieldnames)


def callbacks_state(callbacks: list[BaseCallback]) -> list[dict[str, Any]]:
    """Counters of every callback (schedules run on ``n_calls``) and EvalCallback's history and env."""
    states = []
    for callback in callbacks:
        state: dict[str, Any] = {"type": type(callback).__name__, "n_calls": callback.n_calls}
        if isinstance(callback, EvalCallback):
            state.update({key: copy.deepcopy(getattr(callback, key)) for key in EVAL_CALLBACK_STATE})
            state["eval_env"] = env_snapshot(callback.eval_env)
        states.append(state)
    return states


def restore_callbacks(callbacks: list[BaseCallback], states: list[dict[str, Any]]) -> None:
    names = [type(callback).__name__ for callback in callbacks]
    if names != [state["type"] for state in states]:
        raise ValueError(f"callbacks {names} differ from the checkpoint's {[s['type'] for s in states]}")
    for callback, state in zip(callbacks, states, strict=True):
        callback.n_calls = state["n_calls"]
        if isinstance(callback, EvalCallback):
            for key in EVAL_CALLBACK_STATE:
                setattr(callback, key, copy.deepcopy(state[key]))
            if state["eval_env"] is not None:
                restore_env(callback.eval_env, state["eval_env"])
