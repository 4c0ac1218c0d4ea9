"""Replay memory and sampling cost: FrameStackNStepReplayBuffer vs SB3's ReplayBuffer, measured in one run.

    python benchmarks/bench_replay.py [--size 10000] [--batch 256] [--repeats 30]

For DMC-shaped (9, 84, 84) = 3 RGB frames and Atari-shaped (4, 84, 84) = 4 grayscale frames, each buffer
is filled to capacity with episodes of repeat-padded frame stacks (DMC: 500 steps, truncated; Atari:
random 100-1000 steps, terminated), then prints replay bytes per transition (all arrays' ``nbytes`` over
the capacity) as a multiple of one frame, microseconds per ``add`` and milliseconds per ``sample(batch)``
(median; obs and next_obs of the batch). SB3's ``optimize_memory_usage=True`` variant requires
``handle_timeout_termination=False``, so it cannot bootstrap time-limit truncations.
Target: ours <= 1.05x one frame per transition; SB3's default stores 2k frames (6x for DMC).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from functools import partial

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

from sb3_alix.buffers import FrameStackNStepReplayBuffer

SETUPS = {
    "DMC (9,84,84)": dict(
        k=3, c=3, actions=gym.spaces.Box(-1, 1, (6,), np.float32), lengths=(500, 500), truncate=True
    ),
    "Atari (4,84,84)": dict(k=4, c=1, actions=gym.spaces.Discrete(6), lengths=(100, 1000), truncate=False),
}


def buffer_bytes(buf: ReplayBuffer) -> int:
    """Bytes of every numpy array the buffer holds."""
    return sum(v.nbytes for v in vars(buf).values() if isinstance(v, np.ndarray))


def fill(
    buf: ReplayBuffer, k: int, c: int, action_space: gym.Space, lengths: tuple[int, int], truncate: bool
) -> float:
    """Fill ``buf`` to capacity with one env's episodes; returns microseconds per ``add``."""
    rng = np.random.default_rng(0)
    pool = rng.integers(0, 256, (64, c, 84, 84), dtype=np.uint8)
    obs, t, length = np.concatenate([pool[0]] * k)[None], 0, int(rng.integers(*lengths, endpoint=True))
    total = 0.0
    for step in range(buf.buffer_size):
        next_obs = np.concatenate([obs[0, c:], pool[step % 64]])[None]
        t += 1
        done = t == length
        action = np.array([action_space.sample()])
        info = {"TimeLimit.truncated": done and truncate}
        start = time.perf_counter()
        buf.add(obs, next_obs, action, rng.standard_normal(1).astype(np.float32), np.array([done]), [info])
        total += time.perf_counter() - start
        if done:
            obs, t, length = (
                np.concatenate([pool[step % 63 + 1]] * k)[None],
                0,
                int(rng.integers(*lengths, endpoint=True)),
            )
        else:
            obs = next_obs
    return total / buf.buffer_size * 1e6


def sample_ms(buf: ReplayBuffer, batch: int, repeats: int) -> float:
    """Median milliseconds per ``sample(batch)``."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        buf.sample(batch)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--size", type=int, default=10_000, help="capacity (transitions) of every buffer")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    np.random.seed(0)
    for name, setup in SETUPS.items():
        k, c, action_space = setup["k"], setup["c"], setup["actions"]
        space = gym.spaces.Box(0, 255, (k * c, 84, 84), np.uint8)
        frame = c * 84 * 84
        common = (args.size, space, action_space, "cpu")
        makers: dict[str, Callable[[], ReplayBuffer]] = {
            "ours FrameStackNStep (n=3)": partial(
                FrameStackNStepReplayBuffer, *common, n_steps=3, gamma=0.99, frame_stack=k
            ),
            "SB3 ReplayBuffer": partial(ReplayBuffer, *common),
            "SB3 NStepReplayBuffer (n=3)": partial(NStepReplayBuffer, *common, n_steps=3, gamma=0.99),
            "SB3 optimize_memory_usage (no truncation bootstrap)": partial(
                ReplayBuffer, *common, optimize_memory_usage=True, handle_timeout_termination=False
            ),
        }
        print(f"\n{name}: one frame = {frame} bytes, capacity {args.size}, batch {args.batch}")
        print(f"  {'buffer':<52} {'bytes/transition':>16} {'x frame':>8} {'us/add':>8} {'ms/sample':>10}")
        for label, make in makers.items():
            buf = make()
            per_transition = buffer_bytes(buf) / buf.buffer_size
            add_us = fill(buf, k, c, action_space, setup["lengths"], setup["truncate"])
            ms = sample_ms(buf, args.batch, args.repeats)
            print(
                f"  {label:<52} {per_transition:>16.0f} {per_transition / frame:>8.3f} {add_us:>8.1f} {ms:>10.2f}"
            )
            del buf


if __name__ == "__main__":
    main()
