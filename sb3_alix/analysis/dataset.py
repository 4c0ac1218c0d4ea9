"""The offline data of the self-overfitting experiment (paper section 3.2, appendix B.1).

Transitions of a uniform random policy on ``dmc-cheetah-run`` (the paper: 15,000), kept with
their pixels *and* proprioceptive states so that pixel and state agents learn from the same data.
Frames are stored once (``frames``); each observation is a list of frame indices (oldest first,
the env's rule: after a reset the stack repeats the first frame). The next action of a transition
is the action the data took next; at an episode's end, where the data has none, it is a fresh
draw of the same uniform policy (the SARSA target needs ``a' ~ pi(s')``).

:func:`load_or_collect` caches the dataset as ``.npz`` named by a hash of its settings.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import gymnasium as gym
import numpy as np

import sb3_alix.envs  # noqa: F401  (registers the dmc ids)
from sb3_alix.diagnostics import discounted_returns

SEED_MAX = int(np.iinfo(np.uint32).max)
"""The largest env seed: dm_control's task random is a numpy ``RandomState`` (32-bit seeds)."""
EPISODE_SEED_STRIDE = 100_003


def episode_seed(seed: int, episode: int) -> int:
    """The env seed of ``episode`` (0, 1, ...) of the dataset collected with ``seed``."""
    return seed * EPISODE_SEED_STRIDE + episode


@functools.cache
def _env_limits(env_id: str, episode_seconds: float | None, action_repeat: int) -> tuple[int, int]:
    """Agent steps per episode and the largest frame the env's model renders (its offscreen buffer)."""
    kwargs = {} if episode_seconds is None else {"time_limit": episode_seconds}
    env = gym.make(env_id, action_repeat=action_repeat, **kwargs)
    buffer = env.unwrapped.dm_env.physics.model.vis.global_
    limits = env.spec.max_episode_steps, min(buffer.offwidth, buffer.offheight)
    env.close()
    return limits


@dataclass(frozen=True)
class DataSettings:
    """What determines a dataset (its cache key)."""

    env_id: str = "dmc-cheetah-run"
    transitions: int = 15_000
    image_size: int = 84
    frame_stack: int = 3
    action_repeat: int = 2
    fast_render: bool = False
    episode_seconds: float | None = None  # None: dm_control's limit (10 s = 500 agent steps)
    seed: int = 0

    def env_kwargs(self) -> dict:
        kwargs = dict(
            image_size=self.image_size,
            frame_stack=self.frame_stack,
            action_repeat=self.action_repeat,
            fast_render=self.fast_render,
        )
        if self.episode_seconds is not None:
            kwargs["time_limit"] = self.episode_seconds
        return kwargs

    def make_env(self) -> gym.Env:
        return gym.make(self.env_id, **self.env_kwargs())

    def episode_steps(self) -> int:
        """Agent steps of every episode: DMC episodes end at the time limit only (built once per limit)."""
        return _env_limits(self.env_id, self.episode_seconds, self.action_repeat)[0]

    def max_image_size(self) -> int:
        """The largest ``image_size`` the env renders."""
        return _env_limits(self.env_id, self.episode_seconds, self.action_repeat)[1]

    def completed_transitions(self) -> int:
        """Transitions of completed episodes (the last, cut episode has no Monte-Carlo returns)."""
        return self.transitions // self.episode_steps() * self.episode_steps()

    def max_seed(self) -> int:
        """The largest ``seed`` whose episodes' env seeds (:func:`episode_seed`) fit :data:`SEED_MAX`."""
        episodes = math.ceil(self.transitions / self.episode_steps())
        return (SEED_MAX - (episodes - 1)) // EPISODE_SEED_STRIDE

    def key(self) -> str:
        digest = hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:10]
        return f"{self.env_id}_{self.transitions}x{self.image_size}px_seed{self.seed}_{digest}"


@dataclass
class OfflineDataset:
    """Transition ``t`` is ``(obs_t, state_t, a_t, r_t, obs'_t, state'_t, a'_t)``, in time order."""

    frames: np.ndarray  # (F, 3, H, W) uint8
    obs_frames: np.ndarray  # (N, k) int64 indices into frames, oldest first
    next_obs_frames: np.ndarray  # (N, k)
    states: np.ndarray  # (N, d) float32
    next_states: np.ndarray  # (N, d)
    actions: np.ndarray  # (N, A) float32
    next_actions: np.ndarray  # (N, A)
    rewards: np.ndarray  # (N,) float32
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool, time-limit ends (bootstrapped)

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def episode_ends(self) -> np.ndarray:
        return self.terminated | self.truncated

    def observations(self, idx: np.ndarray, next_obs: bool = False) -> np.ndarray:
        """Stacked uint8 observations ``(len(idx), 3k, H, W)``."""
        frame_idx = (self.next_obs_frames if next_obs else self.obs_frames)[idx]
        stacked = self.frames[frame_idx]  # (B, k, 3, H, W)
        return stacked.reshape(len(idx), -1, *stacked.shape[-2:])

    def mc_returns(self, gamma: float, rewards: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Discounted Monte-Carlo returns of completed episodes (:func:`discounted_returns`)."""
        rewards = self.rewards if rewards is None else rewards
        return discounted_returns(rewards, self.terminated, self.truncated, gamma)

    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of each completed episode."""
        ends = np.flatnonzero(self.episode_ends)
        sums = np.cumsum(self.rewards, dtype=np.float64)[ends]
        return np.diff(np.concatenate([[0.0], sums]))

    def save(self, path: Path) -> None:
        np.savez(path, **{f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def load(cls, path: Path) -> OfflineDataset:
        with np.load(path) as archive:
            return cls(**{f.name: archive[f.name] for f in fields(cls)})


def collect(settings: DataSettings) -> OfflineDataset:
    """Run the uniform random policy for ``settings.transitions`` agent steps (real rendering)."""
    env = settings.make_env()
    rng = np.random.default_rng(settings.seed)
    env.action_space.seed(settings.seed)
    k, n = settings.frame_stack, settings.transitions
    frames, obs_frames, next_obs_frames = [], [], []
    states, next_states, actions, next_actions = [], [], [], []
    rewards, terminated, truncated = [], [], []
    episode = 0
    while len(rewards) < n:
        obs, info = env.reset(seed=episode_seed(settings.seed, episode))
        episode += 1
        episode_frames = [len(frames)]  # global index of the episode's frame s
        frames.append(obs[-3:].copy())
        state, done = info["state"], False
        action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        while not done and len(rewards) < n:
            obs, reward, term, trunc, info = env.step(action)
            done = term or trunc
            episode_frames.append(len(frames))
            frames.append(obs[-3:].copy())
            step = len(episode_frames) - 1  # obs_t is made of frames (step-k, step-1], clamped at 0
            obs_frames.append([episode_frames[max(s, 0)] for s in range(step - k, step)])
            next_obs_frames.append([episode_frames[max(s, 0)] for s in range(step - k + 1, step + 1)])
            next_action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
            states.append(state)
            next_states.append(info["state"])
            actions.append(action)
            next_actions.append(next_action)
            rewards.append(reward)
            terminated.append(term)
            truncated.append(trunc)
            state, action = info["state"], next_action
    env.close()
    return OfflineDataset(
        frames=np.stack(frames),
        obs_frames=np.asarray(obs_frames, dtype=np.int64),
        next_obs_frames=np.asarray(next_obs_frames, dtype=np.int64),
        states=np.asarray(states, dtype=np.float32),
        next_states=np.asarray(next_states, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        next_actions=np.asarray(next_actions, dtype=np.float32),
        rewards=np.asarray(rewards, dtype=np.float32),
        terminated=np.asarray(terminated, dtype=bool),
        truncated=np.asarray(truncated, dtype=bool),
    )


def load_or_collect(settings: DataSettings, cache_dir: Path | str) -> tuple[OfflineDataset, Path, bool]:
    """The cached dataset for ``settings`` or a fresh collection (then cached).

    :return: ``(dataset, path, cached)``; ``cached`` is ``True`` when collection was skipped.
    """
    path = Path(cache_dir) / f"{settings.key()}.npz"
    if path.exists():
        return OfflineDataset.load(path), path, True
    data = collect(settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    data.save(tmp)
    tmp.replace(path)
    return data, path, False


def nstep_windows(episode_ends: np.ndarray, n: int) -> np.ndarray:
    """Index of the last transition of each ``n``-step window: ``min(t + n - 1, end of t's episode,
    last transition)``; windows never cross an episode's end."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    size = len(episode_ends)
    next_end = np.full(size, size - 1, dtype=np.int64)
    upcoming = size - 1
    for t in range(size - 1, -1, -1):
        if episode_ends[t]:
            upcoming = t
        next_end[t] = upcoming
    return np.minimum(np.arange(size) + n - 1, next_end)


def nstep_rewards(rewards: np.ndarray, last: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``sum_{i<m} gamma^i r_{t+i}`` and ``gamma^m`` for windows ``t..last[t]`` (``m`` steps)."""
    t = np.arange(len(rewards))
    m = last - t + 1
    total = np.zeros(len(rewards), dtype=np.float64)
    for i in range(int(m.max(initial=0))):
        inside = i < m
        total[inside] += gamma**i * rewards[t[inside] + i]
    return total.astype(np.float32), (gamma**m).astype(np.float32)
