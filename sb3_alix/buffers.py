"""Frame-efficient n-step replay buffer for SB3 off-policy algorithms on stacked-frame pixels.

Observations are channel-first uint8 stacks ``(k * c, H, W)`` of ``k`` frames with ``c`` channels, the
newest frame last; at a reset the env repeats the first frame ``k`` times. SB3's ``ReplayBuffer``
stores ``obs`` and ``next_obs`` in full (``2k`` frames per transition); :class:`FrameStackNStepReplayBuffer`
stores each frame once and rebuilds both stacks at sample time.

Storage (``B`` slots per env, ``S = ceil(B / min_episode_length)`` start slots per env), one array
``frames`` of shape ``(B + S, n_envs, c, H, W)``:

* rows ``[0, B)``: slot ``i`` holds the newest frame of that transition's ``next_obs``;
* rows ``[B, B + S)``: a ring holding the newest frame of each episode's first ``obs`` (its reset frame).

Per slot the buffer also keeps the step index ``j`` of the transition inside its episode and the
(monotonic, per env) id of the episode's start frame. The frame ``f_s`` of an episode (``f_0`` the reset
frame) sits in row ``i - j + s - 1`` for ``s >= 1`` and in the start ring for ``s = 0``; frames before the
episode's first one are padded with ``f_0``, exactly as the env does.

Validity. ``obs`` of slot ``i`` needs rows ``i - 1 ... i - min(j, k)``, plus the start frame if ``j < k``;
the n-step ``next_obs`` only needs rows between those and the newest slot. A transition is *sampleable*
iff those rows have not been overwritten by the write head (its age, counted from the oldest slot, is at
least ``min(j, k)``) and, when ``j < k``, its episode's start frame is still in the ring. Consequences:
once the ring has wrapped, the ``k`` oldest transitions of each env are never sampled (their oldest
frames are gone), and the ring of ``S`` start frames always holds the start of every episode whose first
transition is still stored when episodes have at least ``min_episode_length`` steps; with shorter episodes
only the first ``k`` transitions of the oldest episodes become unsampleable. :meth:`sample` redraws
unsampleable indices (a few rounds, then it draws from the exactly computed sampleable set, the same
distribution, and raises ``ValueError`` if that is empty); :meth:`_get_samples` refuses them. A buffer
with stored transitions may have none sampleable yet (``tail_windows=False`` and fewer than ``n``
transitions of any episode, e.g. a loaded model refilling a fresh buffer): :meth:`can_sample` says when
it has, cheaply, and our agents update only then (:func:`ready_to_sample`).

N-step targets follow SB3's ``NStepReplayBuffer``: the window of slot ``i`` covers
``m = min(n, steps to the episode's end (inclusive), steps to the newest slot (inclusive))`` transitions;
``rewards = sum_{t<m} gamma^t r_{i+t}``, ``next_observations`` is the ``next_obs`` of the window's last
slot, ``dones`` is 1 only if that slot terminated (a time-limit truncation or the newest slot of an
unfinished episode bootstraps), and ``discounts = gamma^m``. With ``tail_windows=False`` only windows of
``m = n`` transitions of one episode are sampled (the released A-LIX code's and DrQ-v2's choice): the
last ``n - 1`` transitions of each episode, and the newest ``n - 1`` of the episode being written, are
never the start of a window (each still enters the windows of earlier transitions). Episodes shorter
than ``n`` then give no samples.

``add`` verifies the stacking convention (``next_obs`` is ``obs`` shifted by one frame, a new episode's
``obs`` is its reset frame repeated) and raises ``ValueError`` otherwise, e.g. for SB3's zero-padding
``VecFrameStack``. An episode that stops without ``done`` (``learn()`` called again resets the env) is
closed by marking its last stored transition truncated, so its targets bootstrap from its last
``next_obs`` and never run into the next episode.

Saving: a pickle holds what the buffer holds, the slot rows and per-slot arrays up to :meth:`size` and the
start ring's rows in use, rebuilt to the full capacity on load. A checkpoint
(:mod:`sb3_alix.runs.checkpoints`) pickles it without its frames (:class:`SegmentedPickle`): they go to
segment files (:class:`FrameSegment`), each of the frames added since the previous one
(:meth:`write_segment`); a segment stays needed while a stored transition may read a frame in it
(:meth:`live_segments`), and loading applies them oldest first, later ones overwriting reused rows
(start-ring rows that no stored transition reads may then differ from the original's).

On a CUDA device the sampled batch is built in pinned (page-locked) host memory, the stacks gathered
straight into it, and copied to the device without blocking the host (:class:`PinnedStaging`); on the
CPU the tensors share the sampled numpy arrays' memory, as SB3's ``to_torch(copy=False)``. The frames
stay in host memory on every device.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import psutil
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_alix.checks import BadArgument, check_bool, check_int, check_number, require

_SEGMENTS_FOLDER: ContextVar[Path | None] = ContextVar("segments_folder", default=None)
REDRAW_ROUNDS = 8  # rejection rounds of sample() before it draws from the exact sampleable set
RECENT_SLOTS = 64  # newest slots can_sample() checks before the whole buffer


class PinnedBuffer:
    """One pinned host tensor (``array`` is its numpy view) and the CUDA event recorded after the last
    copy out of it."""

    def __init__(self, shape: tuple[int, ...], dtype: np.dtype) -> None:
        self.host = th.from_numpy(np.empty(shape, dtype=dtype)).pin_memory()
        self.array: np.ndarray = self.host.numpy()
        self.copied = th.cuda.Event()

    def wait(self) -> None:
        """Block the host until the last copy out of this buffer has finished (at once if none was made)."""
        self.copied.synchronize()

    def to(self, device: th.device) -> th.Tensor:
        """Start the copy of ``array`` to ``device`` without blocking the host; returns the device tensor
        (stream order makes it safe to use right away)."""
        out = self.host.to(device, non_blocking=True)
        self.copied.record(th.cuda.current_stream(device))
        return out


class PinnedStaging:
    """Reused pinned host buffers for the batches a replay buffer sends to a CUDA device.

    A copy from pageable memory (SB3's ``th.tensor(array, device=...)``) blocks the host until it has
    finished; one from pinned memory with ``non_blocking=True`` does not, so the next batch is sampled
    while this one travels. Each batch entry (``name``, shape, dtype) cycles through ``depth`` buffers,
    allocated on first use; :meth:`buffer` waits for the copy last started from the buffer it hands out,
    so a copy in flight is never overwritten. Memory: ``depth`` buffers per entry and distinct batch shape.

    :param device: the CUDA device the batches go to.
    :param depth: buffers per entry (2: the batch being written and the one in flight).
    """

    def __init__(self, device: th.device | str, depth: int = 2) -> None:
        device = th.device(device)
        if device.type != "cuda":
            raise ValueError(f"PinnedStaging needs a CUDA device, got device={str(device)!r}")
        if not (isinstance(depth, int) and depth >= 1):
            raise ValueError(f"depth must be a positive int, got {depth!r}")
        self.device, self.depth = device, depth
        self._rings: dict[tuple, list[PinnedBuffer]] = {}
        self._turns: dict[tuple, int] = {}

    def buffer(self, name: str, shape: tuple[int, ...], dtype: np.dtype) -> PinnedBuffer:
        """The next pinned buffer of entry ``name`` with ``shape`` and ``dtype``, free to be written."""
        key = (name, tuple(shape), np.dtype(dtype))
        ring = self._rings.setdefault(key, [])
        turn = self._turns.get(key, 0)
        self._turns[key] = (turn + 1) % self.depth
        if turn == len(ring):
            ring.append(PinnedBuffer(key[1], key[2]))
        ring[turn].wait()
        return ring[turn]

    def to_device(self, name: str, array: np.ndarray) -> th.Tensor:
        """``array`` on the device, through the next pinned buffer of entry ``name``."""
        staged = self.buffer(name, array.shape, array.dtype)
        staged.array[...] = array
        return staged.to(self.device)


class FrameSegment(NamedTuple):
    """One file of a buffer's frames (:meth:`FrameStackNStepReplayBuffer.write_segment`), a ``.npy`` array
    ``(rows, c, H, W)``: the slot rows of adds ``[first, stop)`` (add ``t`` is in row ``t % B``) of every
    env, add-major, then each env's start frames of its episodes ``[first_starts[e], stop_starts[e])``."""

    name: str
    first: int
    stop: int
    first_starts: tuple[int, ...]
    stop_starts: tuple[int, ...]


@contextmanager
def segments_in(folder: str | Path) -> Iterator[None]:
    """Inside the block, a buffer unpickled from :class:`SegmentedPickle` reads its segments from ``folder``
    (e.g. a copied checkpoint) instead of the folder they were written to."""
    token = _SEGMENTS_FOLDER.set(Path(folder).absolute())
    try:
        yield
    finally:
        _SEGMENTS_FOLDER.reset(token)


class SegmentedPickle:
    """Pickles ``buffer`` without its frames: unpickling rebuilds it and reads them from ``segments`` (oldest
    first, later ones overwriting rows) in ``folder``, or in the folder of :func:`segments_in`."""

    def __init__(self, buffer: FrameStackNStepReplayBuffer, segments: tuple[FrameSegment, ...], folder: Path):
        self.buffer, self.segments, self.folder = buffer, tuple(segments), Path(folder).absolute()

    def __reduce__(self) -> tuple:
        state = self.buffer.__getstate__()
        state["frames"], state["_start_frames"] = state["frames"][:0], state["_start_frames"][:0]
        state["frame_segments"], state["segments_folder"] = self.segments, self.folder
        return _unpickle_segmented, (type(self.buffer), state)


def _unpickle_segmented(cls: type, state: dict[str, Any]) -> FrameStackNStepReplayBuffer:
    buffer = cls.__new__(cls)
    buffer.__setstate__(state)
    buffer.segments_folder = _SEGMENTS_FOLDER.get() or buffer.segments_folder
    buffer.read_segments()
    return buffer


def _ring_ranges(first: int, stop: int, size: int) -> list[tuple[int, int]]:
    """The rows ``t % size`` of ``t`` in ``[first, stop)`` (at most ``size`` of them) as contiguous ranges."""
    if stop <= first:
        return []
    a, b = first % size, (stop - 1) % size + 1
    return [(a, b)] if a < b else [(a, size), (0, b)]


class FrameStackNStepReplayBuffer(ReplayBuffer):
    """N-step replay buffer storing about one frame per transition (see the module docstring).

    :param buffer_size: max number of transitions (over all envs, split evenly like SB3's)
    :param observation_space: 3-D uint8 ``Box`` ``(frame_stack * c, H, W)``, newest frame last
    :param action_space: action space
    :param device: torch device of the sampled tensors (CUDA: through :class:`PinnedStaging`)
    :param n_envs: number of parallel envs
    :param optimize_memory_usage: must be ``False`` (frames are already shared between obs and next_obs)
    :param handle_timeout_termination: bootstrap through ``infos[i]["TimeLimit.truncated"]`` endings
    :param n_steps: length ``n`` of the n-step return
    :param gamma: discount of the n-step return (use the algorithm's ``gamma``: SB3 algorithms use the
        returned ``discounts`` instead of their own)
    :param frame_stack: number ``k`` of stacked frames per observation
    :param min_episode_length: sizes the ring of episode-start frames to ``ceil(B / min_episode_length)``
        per env, an overhead of ``1 / min_episode_length`` frames per transition
    :param tail_windows: whether an n-step window may start in an episode's last ``n - 1`` transitions,
        with a shorter return bootstrapped from the episode's final observation (``True``, SB3's
        ``NStepReplayBuffer``), or only where ``n`` transitions of the episode follow (``False``)
    """

    @classmethod
    def check_options(
        cls,
        buffer_size: int,
        n_envs: int,
        optimize_memory_usage: bool,
        handle_timeout_termination: bool,
        n_steps: int,
        gamma: float,
        frame_stack: int,
        min_episode_length: int,
        tail_windows: bool,
    ) -> None:
        """The constructor's checks (before anything is built): frames are stored once (no
        ``optimize_memory_usage``); every env keeps more slots than ``frame_stack``."""
        check_int("buffer_size", buffer_size, 1)
        check_int("n_envs", n_envs, 1)
        check_int("n_steps", n_steps, 1)
        check_int("frame_stack", frame_stack, 1)
        check_int("min_episode_length", min_episode_length, 1)
        check_number("gamma", gamma, 0, 1)
        once = f"False ({cls.__name__} stores each frame once)"
        require(optimize_memory_usage is False, "optimize_memory_usage", optimize_memory_usage, once)
        check_bool("handle_timeout_termination", handle_timeout_termination)
        check_bool("tail_windows", tail_windows)
        slots = max(buffer_size // n_envs, 1)
        require(
            slots > frame_stack,
            "buffer_size",
            buffer_size,
            f">= {n_envs * (frame_stack + 1)}: more than frame_stack = {frame_stack} slots for each of n_envs = {n_envs}",
        )

    @staticmethod
    def memory_needed(
        buffer_size: int,
        frame_shape: tuple[int, ...],
        n_envs: int = 1,
        min_episode_length: int = 25,
        slot_bytes: int = 0,
        env_bytes: int = 0,
    ) -> int:
        """Bytes of the buffer's arrays: a frame per slot and per episode-start row, ``slot_bytes`` per slot,
        ``env_bytes`` per env (its episode in progress)."""
        slots = max(buffer_size // n_envs, 1)
        start_rows = math.ceil(slots / min_episode_length)
        return ((slots + start_rows) * math.prod(frame_shape) + slots * slot_bytes + env_bytes) * n_envs

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_steps: int = 1,
        gamma: float = 0.99,
        frame_stack: int = 3,
        min_episode_length: int = 25,
        tail_windows: bool = True,
    ):
        FrameStackNStepReplayBuffer.check_options(  # this class's (a subclass's adds its own)
            buffer_size, n_envs, optimize_memory_usage, handle_timeout_termination, n_steps, gamma,
            frame_stack, min_episode_length, tail_windows,
        )  # fmt: skip
        if not (
            isinstance(observation_space, spaces.Box)
            and len(observation_space.shape) == 3
            and observation_space.dtype == np.uint8
        ):
            raise BadArgument(
                "observation_space", observation_space, "a 3-D uint8 Box (k*c, H, W) of stacked frames"
            )
        channels = observation_space.shape[0]
        require(
            channels % frame_stack == 0,
            "frame_stack",
            frame_stack,
            f"a divisor of the observation's {channels} channels (shape {observation_space.shape})",
        )
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.n_steps = n_steps
        self.gamma = gamma
        self.frame_stack = frame_stack
        self.min_episode_length = min_episode_length
        self.tail_windows = tail_windows
        channels, height, width = self.obs_shape
        self.frame_shape = (channels // frame_stack, height, width)
        self.n_start_frames = math.ceil(self.buffer_size / min_episode_length)

        action_dtype = np.dtype(self._maybe_cast_dtype(action_space.dtype))
        per_slot_bytes = self.action_dim * action_dtype.itemsize + 4 + 1 + 1 + 8 + 8
        env_bytes = math.prod(self.obs_shape) + 1 + 8 + 8 + 8
        needed = self.memory_needed(
            buffer_size, self.frame_shape, n_envs, min_episode_length, per_slot_bytes, env_bytes
        )
        available = psutil.virtual_memory().available
        if needed > available:
            raise MemoryError(
                f"{type(self).__name__}(buffer_size={buffer_size}, observation shape {self.obs_shape}, "
                f"n_envs={n_envs}) needs {needed} bytes ({needed / 1e9:.2f} GB) but only {available} bytes "
                f"({available / 1e9:.2f} GB) are available"
            )

        slots = (self.buffer_size, n_envs)
        self.frames = np.zeros(
            (self.buffer_size + self.n_start_frames, n_envs, *self.frame_shape), dtype=np.uint8
        )
        self.actions = np.zeros((*slots, self.action_dim), dtype=action_dtype)
        self.rewards = np.zeros(slots, dtype=np.float32)
        self.dones = np.zeros(slots, dtype=bool)
        self.timeouts = np.zeros(slots, dtype=bool)
        self.episode_steps = np.zeros(slots, dtype=np.int64)
        self.episode_start_ids = np.zeros(slots, dtype=np.int64)
        # Per-env state of the episode being written
        self._last_next_obs = np.zeros((n_envs, *self.obs_shape), dtype=np.uint8)
        self._episode_open = np.zeros(n_envs, dtype=bool)
        self._step = np.zeros(n_envs, dtype=np.int64)
        self._start_id = np.zeros(n_envs, dtype=np.int64)
        self._n_starts = np.zeros(n_envs, dtype=np.int64)
        self._added = 0  # add() calls since the last reset(): add t wrote slot row t % B
        # the segment files the frames were last saved in (checkpoints), oldest first, and their folder
        self.frame_segments: tuple[FrameSegment, ...] = ()
        self.segments_folder: Path | None = None
        self._staging: PinnedStaging | None = None

    # per-slot arrays, pickled up to size()
    SLOT_ARRAYS: tuple[str, ...] = (
        "actions",
        "rewards",
        "dones",
        "timeouts",
        "episode_steps",
        "episode_start_ids",
    )

    def stored_start_rows(self) -> int:
        """Rows of the start ring in use (from row ``B``): those of the env with the most episodes."""
        return min(int(self._n_starts.max(initial=0)), self.n_start_frames)

    def __getstate__(self) -> dict[str, Any]:
        """The buffer as what it holds: slot rows and per-slot arrays up to :meth:`size`, the start ring's
        rows in use (:meth:`stored_start_rows`); :meth:`__setstate__` rebuilds the full capacity. Pinned
        buffers and CUDA events are not picklable: the staging is rebuilt on the next sample."""
        slots = self.size()
        state = {**self.__dict__, "_staging": None}
        for name in self.SLOT_ARRAYS:
            state[name] = getattr(self, name)[:slots]
        state["frames"] = self.frames[:slots]
        state["_start_frames"] = self.frames[self.buffer_size : self.buffer_size + self.stored_start_rows()]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild the full-capacity arrays (zeros past the stored rows) of a :meth:`__getstate__` state."""
        state = dict(state)
        size = state["buffer_size"]
        for name in (*type(self).SLOT_ARRAYS, "frames"):
            stored = state[name]
            rows = size + state["n_start_frames"] if name == "frames" else size
            state[name] = np.zeros((rows, *stored.shape[1:]), dtype=stored.dtype)
            state[name][: len(stored)] = stored
        starts = state.pop("_start_frames")
        state["frames"][size : size + len(starts)] = starts
        self.__dict__.update(state)

    def needed_starts(self) -> np.ndarray:
        """Per env, the first episode whose start frame a stored transition may read: the oldest stored
        slot's (start frames of older episodes can stay in the ring, unread, when episodes are long)."""
        if self.size() == 0:
            return self._n_starts.copy()
        oldest = self.pos if self.full else 0
        return np.maximum(self.episode_start_ids[oldest], self._n_starts - self.n_start_frames)

    def live_segments(self) -> tuple[FrameSegment, ...]:
        """Those of :attr:`frame_segments` that still hold a frame a stored transition may read (later adds
        overwrite slot rows; older episodes' start frames are no longer read)."""
        slots_from = self._added - self.buffer_size
        starts_from = self.needed_starts()
        return tuple(
            s
            for s in self.frame_segments
            if slots_from < s.stop > s.first
            or any(b > max(a, n) for a, b, n in zip(s.first_starts, s.stop_starts, starts_from, strict=True))
        )

    def write_segment(self, folder: str | Path, after: tuple[FrameSegment, ...] = ()) -> FrameSegment:
        """Write the frames stored since the newest of the segments ``after`` (all stored frames when none) to
        a new file ``frames_<first>-<stop>.npy`` in ``folder``; returns its :class:`FrameSegment`."""
        first = after[-1].stop if after else 0
        first_starts = np.array(after[-1].stop_starts if after else [0] * self.n_envs, dtype=np.int64)
        first = max(first, self._added - self.size())
        first_starts = np.maximum(first_starts, self.needed_starts())
        slot_rows = max(self._added - first, 0) * self.n_envs
        name = f"frames_{first:010d}-{self._added:010d}.npy"
        out = np.lib.format.open_memmap(
            Path(folder, name), mode="w+", dtype=self.frames.dtype,
            shape=(slot_rows + int((self._n_starts - first_starts).sum()), *self.frame_shape),
        )  # fmt: skip
        row = 0
        for a, b in _ring_ranges(first, self._added, self.buffer_size):
            out[row : row + (b - a) * self.n_envs] = self.frames[a:b].reshape(-1, *self.frame_shape)
            row += (b - a) * self.n_envs
        for env, (a, b) in enumerate(zip(first_starts, self._n_starts, strict=True)):
            ids = np.arange(a, b)
            out[row : row + len(ids)] = self.frames[self.buffer_size + ids % self.n_start_frames, env]
            row += len(ids)
        out.flush()
        del out
        return FrameSegment(
            name, first, self._added, tuple(first_starts.tolist()), tuple(self._n_starts.tolist())
        )

    def read_segments(self) -> None:
        """Fill :attr:`frames` from :attr:`frame_segments` in :attr:`segments_folder`, oldest first."""
        for segment in self.frame_segments:
            data = np.load(Path(self.segments_folder, segment.name), mmap_mode="r")
            row = 0
            for a, b in _ring_ranges(segment.first, segment.stop, self.buffer_size):
                self.frames[a:b] = data[row : row + (b - a) * self.n_envs].reshape(
                    b - a, self.n_envs, *self.frame_shape
                )
                row += (b - a) * self.n_envs
            for env, (a, b) in enumerate(zip(segment.first_starts, segment.stop_starts, strict=True)):
                self.frames[self.buffer_size + np.arange(a, b) % self.n_start_frames, env] = data[
                    row : row + b - a
                ]
                row += b - a

    @property
    def staging(self) -> PinnedStaging | None:
        """The pinned staging of the batches when :attr:`device` is CUDA, else ``None`` (follows a change
        of ``device``, as SB3's ``load_replay_buffer`` makes)."""
        if self.device.type != "cuda":
            return None
        staging = self._staging
        if staging is None or staging.device != self.device:
            staging = self._staging = PinnedStaging(self.device)
        return staging

    def _to_device(self, name: str, array: np.ndarray) -> th.Tensor:
        """Batch entry ``name`` as a tensor on :attr:`device` (the CPU: sharing ``array``'s memory)."""
        staging = self.staging
        if staging is None:
            return self.to_torch(array, copy=False)
        return staging.to_device(name, array)

    def _stacks_to_device(
        self, name: str, rows: np.ndarray, envs: np.ndarray, env: VecNormalize | None
    ) -> th.Tensor:
        """The (normalised) stacks of frame ``rows`` of ``envs`` on :attr:`device`; on CUDA without
        normalisation they are gathered straight into a pinned buffer."""
        staging = self.staging
        if staging is None or env is not None:
            return self._to_device(name, self._normalize_obs(self._gather_stacks(rows, envs), env))  # type: ignore[arg-type]
        staged = staging.buffer(name, (len(rows), *self.obs_shape), self.frames.dtype)
        self._gather_stacks(rows, envs, out=staged.array)
        return staged.to(staging.device)

    @property
    def nbytes(self) -> int:
        """Bytes held by all of the buffer's arrays."""
        arrays = (
            self.frames,
            self.actions,
            self.rewards,
            self.dones,
            self.timeouts,
            self.episode_steps,
            self.episode_start_ids,
            self._last_next_obs,
            self._episode_open,
            self._step,
            self._start_id,
            self._n_starts,
        )
        return sum(a.nbytes for a in arrays)

    def reset(self) -> None:
        """Empty the buffer; the next ``add`` of every env must start an episode."""
        super().reset()
        self._episode_open[:] = False
        self._n_starts[:] = 0
        self._added = 0
        self.frame_segments = ()

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store one step of every env: the newest frame of ``next_obs``, plus the reset frame of ``obs``
        for envs starting an episode (raises ``ValueError`` if the frames break the stacking convention,
        or if a reward or action is NaN/Inf; nothing is written then)."""
        for name, values in (("reward", reward), ("action", action)):
            values = np.asarray(values, dtype=np.float64).reshape(self.n_envs, -1)
            bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
            if bad.size:
                raise ValueError(
                    f"non-finite {name} {values[bad[0]].tolist()} from env {int(bad[0])} at transition "
                    f"{self.pos}: fix the environment (or wrap it to clip/replace values); the buffer is unchanged"
                )
        obs = np.asarray(obs).reshape((self.n_envs, *self.obs_shape))
        next_obs = np.asarray(next_obs).reshape((self.n_envs, *self.obs_shape))
        c = self.frame_shape[0]
        if not np.array_equal(next_obs[:, :-c], obs[:, c:]):
            raise ValueError(
                f"next_obs is not obs shifted by one frame of {c} channels: observations must be stacks of "
                f"frame_stack={self.frame_stack} frames with the newest frame last"
            )
        continuing = self._episode_open & (obs == self._last_next_obs).reshape(self.n_envs, -1).all(axis=1)
        interrupted = self._episode_open & ~continuing
        # An episode left without `done` (e.g. the env was reset by a new `learn()` call) ends truncated
        self.timeouts[(self.pos - 1) % self.buffer_size, interrupted] = True
        for env_idx in np.flatnonzero(~continuing):
            stack = obs[env_idx].reshape(self.frame_stack, -1)
            if not (stack == stack[-1]).all():
                raise ValueError(
                    f"env {env_idx}: obs starts an episode (previous step was done, or obs is not the previous "
                    "next_obs) but is not its first frame repeated frame_stack times; the buffer needs "
                    "repeat-padded resets (not zero padding) and obs equal to the previous next_obs"
                )
            self._start_id[env_idx] = self._n_starts[env_idx]
            self._n_starts[env_idx] += 1
            row = self.buffer_size + self._start_id[env_idx] % self.n_start_frames
            self.frames[row, env_idx] = obs[env_idx, -c:]
            self._step[env_idx] = 0

        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        if self.handle_timeout_termination:
            truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos], dtype=bool)
        else:
            truncated = np.zeros(self.n_envs, dtype=bool)
        self.frames[self.pos] = next_obs[:, -c:]
        self.actions[self.pos] = np.asarray(action).reshape((self.n_envs, self.action_dim))
        self.rewards[self.pos] = np.asarray(reward).reshape(self.n_envs)
        self.dones[self.pos] = done
        self.timeouts[self.pos] = truncated
        self.episode_steps[self.pos] = self._step
        self.episode_start_ids[self.pos] = self._start_id
        self._step += 1
        self._episode_open = ~(done | truncated)
        self._last_next_obs[:] = next_obs

        self._added += 1
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def sampleable(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """Boolean mask: whether each ``(slot, env)`` holds a stored transition whose frames are all intact
        (and, with ``tail_windows=False``, which starts a window of ``n`` transitions of its episode)."""
        batch_inds = np.asarray(batch_inds)
        env_indices = np.asarray(env_indices)
        age = (batch_inds - (self.pos if self.full else 0)) % self.buffer_size
        steps = self.episode_steps[batch_inds, env_indices]
        start_kept = (
            self._n_starts[env_indices] - self.episode_start_ids[batch_inds, env_indices]
            <= self.n_start_frames
        )
        k = self.frame_stack
        valid = (age < self.size()) & (age >= np.minimum(steps, k)) & ((steps >= k) | start_kept)
        if self.tail_windows or self.n_steps == 1:
            return valid
        # n - 1 stored transitions follow the slot, and its episode does not end before the last of them
        following = (self.pos - 1 - batch_inds) % self.buffer_size
        window = (batch_inds[..., None] + np.arange(self.n_steps - 1)) % self.buffer_size
        envs = env_indices[..., None]
        ends = (self.dones[window, envs] | self.timeouts[window, envs]).any(axis=-1)
        return valid & (following >= self.n_steps - 1) & ~ends

    def can_sample(self) -> bool:
        """Whether :meth:`sample` can draw: some stored transition is sampleable. Checks the newest
        ``RECENT_SLOTS`` slots of every env (where a warm buffer's newest windows start), the whole buffer
        only when none of them is sampleable (as while a fresh buffer refills); draws nothing."""
        recent = (self.pos - 1 - np.arange(min(self.size(), RECENT_SLOTS))) % self.buffer_size
        if self._sampleable_flat(recent).size:
            return True
        return self.size() > RECENT_SLOTS and self._sampleable_flat(np.arange(self.size())).size > 0

    def _sampleable_flat(self, slots: np.ndarray) -> np.ndarray:
        """Flat indices ``slot * n_envs + env`` (the layout of ``array[:size].ravel()``) of the sampleable
        pairs among ``slots`` x all envs."""
        flat = (slots[:, None] * self.n_envs + np.arange(self.n_envs)).ravel()
        return flat[self.sampleable(*np.divmod(flat, self.n_envs))]

    def _draw_sampleable(
        self, count: int, weights: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``count`` ``(slot, env)`` pairs drawn among all sampleable ones, uniformly or in proportion to
        the flat ``weights`` (one ``O(size * n_envs)`` pass); ``ValueError`` when there are none."""
        flat = self._sampleable_flat(np.arange(self.size()))
        if flat.size == 0:
            raise self._nothing_sampleable()
        if weights is None:
            picks = np.random.randint(0, flat.size, size=count)
        else:
            cumulative = np.cumsum(weights[flat])
            picks = np.searchsorted(
                cumulative, np.random.uniform(0, cumulative[-1], size=count), side="right"
            )
        return np.divmod(flat[np.minimum(picks, flat.size - 1)], self.n_envs)

    def _nothing_sampleable(self) -> ValueError:
        """The error of sampling with no sampleable transition, naming the buffer's state."""
        window = self.n_steps > 1 and not self.tail_windows
        need = f"{self.n_steps} stored transitions of its episode" if window else "its frames stored"
        return ValueError(
            f"{type(self).__name__} has no sampleable transition: {self.size()} stored per env "
            f"(n_envs={self.n_envs}, n_steps={self.n_steps}, tail_windows={self.tail_windows}) and one needs "
            f"{need}; sample once can_sample() is True"
        )

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """Sample ``batch_size`` transitions uniformly among the sampleable ones (numpy's global RNG,
        drawing slots then envs like SB3, redrawing the few unsampleable draws, for at most
        ``REDRAW_ROUNDS`` rounds); ``ValueError`` when none is sampleable (see :meth:`can_sample`)."""
        upper_bound = self.size()
        if upper_bound == 0:
            raise self._nothing_sampleable()
        batch_inds = np.random.randint(0, upper_bound, size=batch_size)
        env_indices = np.random.randint(0, self.n_envs, size=batch_size)
        redraw = ~self.sampleable(batch_inds, env_indices)
        for _ in range(REDRAW_ROUNDS):
            if not redraw.any():
                break
            count = int(redraw.sum())
            batch_inds[redraw] = np.random.randint(0, upper_bound, size=count)
            env_indices[redraw] = np.random.randint(0, self.n_envs, size=count)
            redraw = ~self.sampleable(batch_inds, env_indices)
        if redraw.any():
            batch_inds[redraw], env_indices[redraw] = self._draw_sampleable(int(redraw.sum()))
        return self._get_samples(batch_inds, env=env, env_indices=env_indices)

    def _get_samples(
        self,
        batch_inds: np.ndarray,
        env: VecNormalize | None = None,
        env_indices: np.ndarray | None = None,
    ) -> ReplayBufferSamples:
        """N-step samples of the given slots (envs drawn like SB3 when ``env_indices`` is None); raises
        ``ValueError`` for unsampleable ones."""
        batch_inds = np.asarray(batch_inds)
        if env_indices is None:
            env_indices = np.random.randint(0, self.n_envs, size=batch_inds.shape)
        env_indices = np.asarray(env_indices)
        bad = ~self.sampleable(batch_inds, env_indices)
        if bad.any():
            raise ValueError(
                f"(slot, env) pairs {list(zip(batch_inds[bad].tolist(), env_indices[bad].tolist(), strict=True))} "
                "are not sampleable: empty, or their frames were overwritten by the write head"
            )
        size, n = self.buffer_size, self.n_steps
        envs = env_indices[:, None]

        # N-step window, as SB3's NStepReplayBuffer, never passing the newest slot
        steps = np.arange(n)
        window = (batch_inds[:, None] + steps) % size
        rewards_seq = self._normalize_reward(self.rewards[window, envs], env)
        ends = self.dones[window, envs] | self.timeouts[window, envs]
        last = np.where(ends.any(axis=1), ends.argmax(axis=1), n - 1)
        last = np.minimum(last, (self.pos - 1 - batch_inds) % size)
        mask = steps <= last[:, None]
        discounts = self.gamma ** mask.sum(axis=1, keepdims=True).astype(np.float32)
        powers = self.gamma ** np.arange(n, dtype=np.float32).reshape(1, -1)
        returns = (rewards_seq * powers * mask).sum(axis=1, keepdims=True)
        last_inds = (batch_inds + last) % size
        dones = (self.dones[last_inds, env_indices] & ~self.timeouts[last_inds, env_indices])[:, None]

        # Frame rows of the stacks, oldest frame first; frames before the episode's first are its reset frame
        lag = np.arange(self.frame_stack - 1, -1, -1)
        start_rows = (size + self.episode_start_ids[batch_inds, env_indices] % self.n_start_frames)[:, None]
        first_steps = self.episode_steps[batch_inds, env_indices][:, None]
        obs_rows = np.where(first_steps - lag >= 1, (batch_inds[:, None] - lag - 1) % size, start_rows)
        next_rows = np.where(
            first_steps + last[:, None] - lag >= 0, (last_inds[:, None] - lag) % size, start_rows
        )

        return ReplayBufferSamples(
            observations=self._stacks_to_device("observations", obs_rows, envs, env),
            actions=self._to_device("actions", self.actions[batch_inds, env_indices]),
            next_observations=self._stacks_to_device("next_observations", next_rows, envs, env),
            dones=self._to_device("dones", dones.astype(np.float32)),
            rewards=self._to_device("rewards", returns),
            discounts=self._to_device("discounts", discounts),
        )

    def _gather_stacks(self, rows: np.ndarray, envs: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Stacks ``(batch, k*c, H, W)`` from frame ``rows`` ``(batch, k)`` of ``envs`` ``(batch, 1)``,
        written into ``out`` (a C-contiguous array of that shape and the frames' dtype) when given."""
        flat = self.frames.reshape(-1, *self.frame_shape)
        inds = rows * self.n_envs + envs
        if out is None:
            return np.take(flat, inds, axis=0).reshape(len(rows), *self.obs_shape)
        if not out.flags.c_contiguous:
            raise ValueError("out must be C-contiguous (its reshape must be a view)")
        # mode="clip" writes into out directly ("raise" buffers a copy); the rows are in range by construction
        np.take(flat, inds, axis=0, out=out.reshape(*rows.shape, *self.frame_shape), mode="clip")
        return out


def ready_to_sample(buffer: ReplayBuffer) -> bool:
    """Whether ``buffer`` can serve a batch now: ours once a transition is sampleable
    (:meth:`FrameStackNStepReplayBuffer.can_sample`), any other once it holds one (SB3's buffers
    sample whatever they hold)."""
    if isinstance(buffer, FrameStackNStepReplayBuffer):
        return buffer.can_sample()
    return buffer.size() > 0


class PrioritizedReplayBufferSamples(NamedTuple):
    """:class:`ReplayBufferSamples` plus importance weights and the sampled ``(slot, env)`` pairs."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor
    weights: th.Tensor
    indices: np.ndarray
    env_indices: np.ndarray


class PrioritizedFrameStackNStepReplayBuffer(FrameStackNStepReplayBuffer):
    """Proportional prioritised replay (Schaul et al. 2016, eqs. 1 and 2) on the frame-stack buffer.

    ``P(i) = p_i^alpha / sum_k p_k^alpha``; new transitions get the largest priority seen so far;
    importance weights ``w_i = (N P(i))^-beta``, divided by the batch maximum. The rare draws that are
    not sampleable (their oldest frames were just overwritten) are redrawn. Sampling is a binary search
    in the cumulative sum of the priorities (one ``O(N)`` pass per batch).

    :param alpha: priority exponent (0.5, DER).
    :param beta: importance-sampling exponent; the algorithm anneals it (0.4 -> 1 in DER).
    :param priority_eps: added to ``|priority|`` so that no stored transition has probability 0.
    """

    SLOT_ARRAYS = (*FrameStackNStepReplayBuffer.SLOT_ARRAYS, "priorities")

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_steps: int = 1,
        gamma: float = 0.99,
        frame_stack: int = 3,
        min_episode_length: int = 25,
        tail_windows: bool = True,
        alpha: float = 0.5,
        beta: float = 0.4,
        priority_eps: float = 1e-6,
    ) -> None:
        self.check_priorities(alpha, beta, priority_eps)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_steps=n_steps,
            gamma=gamma,
            frame_stack=frame_stack,
            min_episode_length=min_episode_length,
            tail_windows=tail_windows,
        )
        self.alpha, self.beta, self.priority_eps = alpha, beta, priority_eps
        self.priorities = np.zeros((self.buffer_size, self.n_envs), dtype=np.float64)  # p_i^alpha
        self.max_priority = 1.0

    @classmethod
    def check_options(cls, alpha: float, beta: float, priority_eps: float, **options: Any) -> None:
        """The constructor's checks (before anything is built): the base's ``options``, then these."""
        super().check_options(**options)
        cls.check_priorities(alpha, beta, priority_eps)

    @staticmethod
    def check_priorities(alpha: float, beta: float, priority_eps: float) -> None:
        check_number("alpha", alpha, 0)
        check_number("beta", beta, 0, 1)
        check_number("priority_eps", priority_eps, above=0)

    @property
    def nbytes(self) -> int:
        return super().nbytes + self.priorities.nbytes

    def add(self, *args: Any, **kwargs: Any) -> None:
        pos = self.pos
        super().add(*args, **kwargs)
        self.priorities[pos] = self.max_priority**self.alpha

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> PrioritizedReplayBufferSamples:  # type: ignore[override]
        """``batch_size`` transitions drawn with probability ``P(i)`` among the sampleable ones (numpy's
        global RNG; redraws bounded as :meth:`FrameStackNStepReplayBuffer.sample`'s)."""
        if self.size() == 0:
            raise self._nothing_sampleable()
        flat = self.priorities[: self.size()].ravel()
        cumulative = np.cumsum(flat)
        total = cumulative[-1]
        flat_inds = np.searchsorted(cumulative, np.random.uniform(0, total, size=batch_size), side="right")
        batch_inds, env_indices = np.divmod(np.minimum(flat_inds, flat.size - 1), self.n_envs)
        redraw = ~self.sampleable(batch_inds, env_indices)
        for _ in range(REDRAW_ROUNDS):
            if not redraw.any():
                break
            draws = np.searchsorted(cumulative, np.random.uniform(0, total, size=int(redraw.sum())), "right")
            batch_inds[redraw], env_indices[redraw] = np.divmod(np.minimum(draws, flat.size - 1), self.n_envs)
            redraw = ~self.sampleable(batch_inds, env_indices)
        if redraw.any():
            batch_inds[redraw], env_indices[redraw] = self._draw_sampleable(int(redraw.sum()), weights=flat)
        probs = self.priorities[batch_inds, env_indices] / total
        weights = (flat.size * probs) ** -self.beta
        samples = self._get_samples(batch_inds, env=env, env_indices=env_indices)
        return PrioritizedReplayBufferSamples(
            *samples,
            weights=self._to_device("weights", (weights / weights.max()).astype(np.float32)[:, None]),
            indices=batch_inds,
            env_indices=env_indices,
        )

    def update_priorities(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, priorities: np.ndarray
    ) -> None:
        """Set the priorities ``p_i = |priority_i| + priority_eps`` of sampled ``(slot, env)`` pairs."""
        p = np.abs(np.asarray(priorities, dtype=np.float64).reshape(-1)) + self.priority_eps
        self.priorities[batch_inds, env_indices] = p**self.alpha
        self.max_priority = max(self.max_priority, float(p.max()))
