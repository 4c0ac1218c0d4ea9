"""Resumable checkpoints: everything a run needs to continue as if it had never stopped.

Two tiers: the core checkpoint (this module: the model through SB3's ``save`` / ``load``, the replay
buffer, the RNG states, the callbacks' state) and the env snapshots that the env families opt into
(:mod:`sb3_alix.envs.snapshots`), without which a resumed run restarts its episodes.

A checkpoint is a folder ``<run>/checkpoints/step_<agent steps, 10 digits>/`` (paths:
:mod:`sb3_alix.layout`) holding

* ``model.zip``: SB3's save: the policy (with A-LIX's S and its Adam moments, which are buffers), every
  optimizer, and the algorithm's attributes (step and update counters, the schedules' progress, the
  action space with its RNG, the last observation);
* ``replay_buffer.pkl``: the replay buffer (``save_replay_buffer``); for our
  :class:`~sb3_alix.buffers.FrameStackNStepReplayBuffer` without its frames, which are in
  ``frames_<first add>-<stop add>.npy`` segment files (:class:`~sb3_alix.buffers.FrameSegment`): each
  checkpoint writes one of the frames added since the previous checkpoint and hard-links the previous
  segments that still hold stored frames (a segment's disk space goes with the last checkpoint linking it);
* ``run_state.pkl``: the RNG states (global and the action space's, which ``load`` reseeds), the env
  snapshots of the training and evaluation envs, the callbacks' counters and evaluation history;
* ``manifest.json``, written last: the format (:data:`FORMAT_VERSION`), the step and each file's size and
  SHA-256.

It is written to a hidden sibling folder and renamed into place, so a crash leaves either the whole
checkpoint or none of it; only the newest ``keep`` are kept. :func:`find_checkpoint` checks every file
against the manifest and names the first that is missing, truncated or corrupted.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import pickle
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.type_aliases import GymEnv

from sb3_alix import layout
from sb3_alix.buffers import FrameSegment, FrameStackNStepReplayBuffer, SegmentedPickle, segments_in
from sb3_alix.envs.snapshots import env_snapshot, restore_env
from sb3_alix.runs.interrupts import Interrupts, TrainingInterrupted
from sb3_alix.saving import fsync

FORMAT_VERSION = 1  # the manifest's "format"; this version reads only it (docs/checkpoints.md)
MANIFEST = "manifest.json"
# what EvalCallback keeps between evaluations (its schedule runs on n_calls)
EVAL_CALLBACK_STATE = (
    "evaluations_results",
    "evaluations_timesteps",
    "evaluations_length",
    "evaluations_successes",
    "best_mean_reward",
    "last_mean_reward",
)


class CheckpointError(ValueError):
    """A checkpoint that can't be used: missing, truncated or corrupted files (a bad input to the
    command that names it, which answers it with one line)."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def read_manifest(checkpoint: str | Path) -> dict[str, Any]:
    """The manifest of ``checkpoint`` (files not checked); raises :class:`CheckpointError`."""
    manifest_path = Path(checkpoint) / MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text())
        manifest["files"].items()
    except FileNotFoundError as error:
        raise CheckpointError(
            f"checkpoint {checkpoint} has no {MANIFEST} (not a checkpoint folder?)"
        ) from error
    except (ValueError, KeyError, TypeError, AttributeError) as error:
        raise CheckpointError(f"checkpoint file {manifest_path} is corrupted: {error}") from error
    if manifest.get("format") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {checkpoint} has format {manifest.get('format')!r}; this version of sb3_alix "
            f"reads format {FORMAT_VERSION}"
        )
    return manifest


def validate(checkpoint: str | Path) -> dict[str, Any]:
    """The manifest of ``checkpoint`` after checking every file it lists; raises :class:`CheckpointError`."""
    checkpoint = Path(checkpoint)
    manifest = read_manifest(checkpoint)
    for name, expected in manifest["files"].items():
        path = checkpoint / name
        if not path.is_file():
            raise CheckpointError(f"checkpoint file {path} is missing")
        size = path.stat().st_size
        if size != expected["bytes"]:
            raise CheckpointError(
                f"checkpoint file {path} is truncated or corrupted: {size} bytes, expected {expected['bytes']}"
            )
        if _sha256(path) != expected["sha256"]:
            raise CheckpointError(
                f"checkpoint file {path} is corrupted: its SHA-256 differs from {MANIFEST}'s"
            )
    return manifest


def find_checkpoint(path: str | Path, fallback: bool = False) -> Path:
    """The checkpoint to resume from: ``path`` itself if it is a checkpoint folder, else the newest under
    ``path/checkpoints`` (or ``path`` as a ``checkpoints`` folder). A bad newest checkpoint raises
    :class:`CheckpointError` unless ``fallback``, which takes the newest good one (and says which it skipped)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path} does not exist: expected a run folder or a checkpoint folder")
    if (path / MANIFEST).is_file():
        validate(path)
        return path
    folder = layout.checkpoints_of(path)
    candidates = layout.list_checkpoints(folder)
    if not candidates:
        raise CheckpointError(f"no checkpoints in {folder} (was the run started with --checkpoint-freq > 0?)")
    errors = []
    for candidate in reversed(candidates):
        try:
            validate(candidate)
        except CheckpointError as error:
            if not fallback:
                older = "; pass --resume-fallback to resume from an older one" if len(candidates) > 1 else ""
                raise CheckpointError(f"{error}{older}") from error
            errors.append(str(error))
            continue
        for message in errors:
            print(f"skipping a bad checkpoint: {message}")
        return candidate
    raise CheckpointError("no usable checkpoint: " + "; ".join(errors))


def save_checkpoint(
    model: BaseAlgorithm, folder: str | Path, callbacks: list[BaseCallback] = (), keep: int = 2
) -> Path:
    """Write the run's checkpoint at ``model.num_timesteps`` atomically; keep the newest ``keep``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    final = layout.step_dir(folder, model.num_timesteps)
    partial = layout.partial_dir(final, os.getpid())
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    model.save(partial / "model.zip")
    buffer = getattr(model, "replay_buffer", None)
    linked: dict[str, Any] = {}
    if isinstance(buffer, FrameStackNStepReplayBuffer):
        segments, linked = _link_segments(buffer, partial)
        segments = (*segments, buffer.write_segment(partial, after=segments))
        with open(partial / "replay_buffer.pkl", "wb") as file:
            pickle.dump(SegmentedPickle(buffer, segments, final), file, protocol=pickle.HIGHEST_PROTOCOL)
    elif buffer is not None:
        model.save_replay_buffer(partial / "replay_buffer.pkl")
    state = {
        "rng": rng_state(model),
        "env": env_snapshot(model.get_env()),
        "callbacks": callbacks_state(list(callbacks)),
    }
    with open(partial / "run_state.pkl", "wb") as file:
        pickle.dump(state, file, protocol=pickle.HIGHEST_PROTOCOL)
    files = dict(linked)
    for path in sorted(partial.iterdir()):
        if path.name not in linked:
            fsync(path)
            files[path.name] = {"bytes": path.stat().st_size, "sha256": _sha256(path)}
    manifest = {
        "format": FORMAT_VERSION,
        "num_timesteps": model.num_timesteps,
        "algorithm": type(model).__name__,
        "env_restored_exactly": state["env"] is not None,
        "files": files,
    }
    (partial / MANIFEST).write_text(json.dumps(manifest, indent=1))
    fsync(partial / MANIFEST)
    if final.exists():  # a checkpoint at this step from an earlier attempt of the run
        shutil.rmtree(final)
    os.rename(partial, final)
    fsync(folder)
    if isinstance(buffer, FrameStackNStepReplayBuffer):
        buffer.frame_segments, buffer.segments_folder = segments, final
    for old in layout.list_checkpoints(folder)[: -max(keep, 1)]:
        shutil.rmtree(old)
    return final


def _link_segments(
    buffer: FrameStackNStepReplayBuffer, partial: Path
) -> tuple[tuple[FrameSegment, ...], dict[str, Any]]:
    """Hard-link into ``partial`` the buffer's live segments from the checkpoint they are in, with their
    manifest entries (not hashed again); none if that checkpoint or one of them is gone (or the file
    system has no hard links): the new segment then holds every stored frame."""
    live = buffer.live_segments()
    if not live:
        return (), {}
    source = Path(buffer.segments_folder)
    try:
        entries = read_manifest(source)["files"]
        linked = {segment.name: entries[segment.name] for segment in live}
        for name in linked:
            os.link(source / name, partial / name)
    except (CheckpointError, KeyError, OSError):
        for segment in live:
            (partial / segment.name).unlink(missing_ok=True)
        return (), {}
    return live, linked


def restore_checkpoint(
    checkpoint: str | Path,
    algo_cls: type[BaseAlgorithm],
    env: GymEnv,
    callbacks: list[BaseCallback] | None = None,
    *,
    device: th.device | str = "auto",
    validated: bool = False,
) -> tuple[BaseAlgorithm, dict[str, Any]]:
    """The model of ``checkpoint``, loaded by ``algo_cls.load`` on ``env`` (built as the run's) with its
    replay buffer, and the manifest; ``env`` continues its episodes (when the checkpoint has their
    snapshot), ``callbacks`` (the list given to :func:`save_checkpoint`; ``None``: leave callbacks alone)
    their counters, and the RNGs their streams. Then ``model.learn(total - model.num_timesteps,
    reset_num_timesteps=False)`` continues the run. ``validated``: the caller has just checked the files
    (:func:`find_checkpoint`), skip hashing them again."""
    checkpoint = Path(checkpoint)
    manifest = read_manifest(checkpoint) if validated else validate(checkpoint)
    if manifest["algorithm"] != algo_cls.__name__:
        raise CheckpointError(
            f"checkpoint {checkpoint} is of {manifest['algorithm']}, not {algo_cls.__name__}"
        )
    with open(checkpoint / "run_state.pkl", "rb") as file:
        state = pickle.load(file)
    # without an env snapshot, learn() resets the env and the buffer closes the cut episode as truncated
    model = algo_cls.load(checkpoint / "model.zip", env=env, device=device, force_reset=state["env"] is None)
    if (checkpoint / "replay_buffer.pkl").is_file():
        with segments_in(checkpoint):  # where the checkpoint is now (a copied run's)
            model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
    if state["env"] is not None:
        restore_env(model.get_env(), state["env"])
    if callbacks is not None:
        restore_callbacks(list(callbacks), state["callbacks"])
    set_rng_state(model, state["rng"])  # load seeded them all again (its _setup_model)
    return model, manifest


def rng_state(model: BaseAlgorithm) -> dict[str, Any]:
    """The random streams a run draws from: the global ones (replay sampling, noise, augmentation) and
    the action space's (random actions before learning starts, epsilon-greedy)."""
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": th.get_rng_state(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    return state


def set_rng_state(model: BaseAlgorithm, state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    model.action_space.np_random.bit_generator.state = state["action_space"]
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])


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


class ResumableCheckpointCallback(BaseCallback):
    """Checkpoint the run every ``save_freq`` agent steps (0: never) into ``folder`` (see
    :func:`save_checkpoint`), and at a SIGINT / SIGTERM recorded by ``interrupts``
    (:mod:`sb3_alix.runs.interrupts`), after which it stops the run with
    :class:`~sb3_alix.runs.interrupts.TrainingInterrupted`.

    It saves at the start of a rollout, where the previous rollout's transitions are stored and its
    gradient steps done, so a resumed ``learn()`` picks up exactly there. ``callbacks``: the run's other
    callbacks, whose state goes into the checkpoint.
    """

    def __init__(
        self,
        save_freq: int,
        folder: str | Path,
        keep: int = 2,
        callbacks: list[BaseCallback] | None = None,
        verbose: int = 1,
        interrupts: Interrupts | None = None,
    ) -> None:
        super().__init__(verbose)
        if save_freq < 0 or keep < 1:
            raise ValueError(f"save_freq must be >= 0 and keep >= 1, got {save_freq} and {keep}")
        self.save_freq, self.folder, self.keep = save_freq, Path(folder), keep
        self.run_callbacks = callbacks if callbacks is not None else []
        self.interrupts = interrupts
        self._last_saved: int | None = None

    def _on_training_start(self) -> None:
        self._last_saved = self.model.num_timesteps  # nothing to save before the first new step
        for partial in layout.partial_dirs(self.folder):  # left by a crash mid-write
            shutil.rmtree(partial, ignore_errors=True)

    def _on_rollout_start(self) -> None:
        step = self.model.num_timesteps
        signum = self.interrupts.pending if self.interrupts is not None else None
        due = self.save_freq > 0 and step // self.save_freq > self._last_saved // self.save_freq
        if due or signum is not None:
            path = save_checkpoint(self.model, self.folder, self.run_callbacks, self.keep)
            self._last_saved = step
            if self.verbose:
                print(f"checkpoint: {path}")
            if signum is not None:
                raise TrainingInterrupted(signum, path, step)

    def _on_step(self) -> bool:
        return True
