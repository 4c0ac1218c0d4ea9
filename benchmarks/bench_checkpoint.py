"""Bytes written and seconds per resumable checkpoint at the paper's DMC shapes, as the replay fills.

    python benchmarks/bench_checkpoint.py [--capacity 1000000] [--steps 1000 10000 100000] [--after 100]

A ``TD3ALIX`` with the paper's networks on ``pixel-reach`` at DMC's shapes (9x84x84 observations: three
84x84 RGB frames; 500-step episodes) and a replay of ``--capacity`` transitions, filled step by step
with random frames (not by acting: only the checkpoint is timed). At each of ``--steps`` stored steps
:func:`sb3_alix.runs.checkpoints.save_checkpoint` writes a periodic checkpoint (keeping 2, as train.py); then,
``--after`` steps after the last one, the checkpoint a SIGTERM takes. Each row: bytes the checkpoint
wrote (its files that are not hard links to an earlier checkpoint's), of which frames, and seconds
(wall clock, fsyncs included). The replay's capacity is allocated lazily and only the stored rows are
touched, so memory follows ``max(--steps) + --after`` stored frames (2.1 GB at 100k), not the capacity
(21 GB at 1M): the buffer's check that the whole capacity fits in the available memory (a run fills
it eventually) is replaced by one for the rows stored here.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import psutil
from stable_baselines3.common.env_util import make_vec_env

from sb3_alix import buffers
from sb3_alix.runs.checkpoints import save_checkpoint
from sb3_alix.td3_alix import TD3ALIX

EPISODE = 500  # DMC: 1000 env steps, action repeat 2


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--capacity", type=int, default=1_000_000, help="replay capacity (transitions)")
    parser.add_argument("--steps", type=int, nargs="+", default=[1000, 10_000, 100_000],
                        help="stored steps at the periodic checkpoints (increasing)")  # fmt: skip
    parser.add_argument(
        "--after", type=int, default=100, help="steps from the last periodic to the SIGTERM one"
    )
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--hidden-dim", type=int, default=1024, help="the networks' width (paper: 1024)")
    parser.add_argument(
        "--folder", default=None, help="where to write the checkpoints (default: a temp folder)"
    )
    args = parser.parse_args(argv)
    if args.steps != sorted(set(args.steps)) or args.steps[0] < 1 or args.after < 0:
        parser.error(
            f"--steps must increase from >= 1 and --after be >= 0, got {args.steps} and {args.after}"
        )
    if args.steps[-1] + args.after > args.capacity:
        parser.error(
            f"--steps up to {args.steps[-1]} plus --after {args.after} exceed --capacity {args.capacity}"
        )
    return args


def build(args: argparse.Namespace) -> TD3ALIX:
    env = make_vec_env(
        "pixel-reach", n_envs=1, seed=0, env_kwargs=dict(image_size=args.image_size, episode_length=EPISODE)
    )
    frame = 3 * args.image_size**2
    stored = (args.steps[-1] + args.after) * frame * 1.1  # rows touched (the start ring's too), with room
    available = psutil.virtual_memory().available
    if stored > available:
        raise SystemExit(
            f"--steps {args.steps[-1]} + --after {args.after} need {stored / 1e9:.1f} GB, {available / 1e9:.1f} GB available"
        )
    lazily = mock.Mock(return_value=mock.Mock(available=max(available, 2 * args.capacity * frame)))
    with mock.patch.object(buffers.psutil, "virtual_memory", lazily):  # only the stored rows get touched
        model = TD3ALIX(
            "CnnPolicy",
            env,
            buffer_size=args.capacity,
            seed=0,
            policy_kwargs=dict(hidden_dim=args.hidden_dim),
        )
    model._setup_learn(0)  # the env reset, as learn() starts
    return model


def fill(model: TD3ALIX, steps: int, rng: np.random.Generator) -> None:
    """``steps`` more transitions of random frames in 500-step episodes (truncated, as DMC's)."""
    buffer = model.replay_buffer
    c = buffer.frame_shape[0]
    pool = rng.integers(0, 256, (64, *buffer.frame_shape), dtype=np.uint8)
    obs = (
        buffer._last_next_obs
        if buffer._episode_open[0]
        else np.concatenate([pool[0]] * buffer.frame_stack)[None]
    )
    for _ in range(steps):
        t = int(buffer._step[0]) + 1 if buffer._episode_open[0] else 1
        next_obs = np.concatenate([obs[0, c:], pool[rng.integers(64)]])[None]
        done = t == EPISODE
        buffer.add(obs, next_obs, rng.uniform(-1, 1, (1, buffer.action_dim)).astype(np.float32), np.ones(1, np.float32),
                   np.array([done]), [{"TimeLimit.truncated": done}])  # fmt: skip
        obs = np.concatenate([pool[rng.integers(64)]] * buffer.frame_stack)[None] if done else next_obs
    model.num_timesteps += steps


def new_bytes(checkpoint: Path) -> tuple[int, int]:
    """Bytes of the checkpoint's files that no earlier checkpoint links (all, frames segments)."""
    files = [p for p in checkpoint.iterdir() if p.stat().st_nlink == 1]
    return sum(p.stat().st_size for p in files), sum(
        p.stat().st_size for p in files if p.name.startswith("frames_")
    )


def main(argv: list[str] | None = None) -> None:
    args = arguments(argv)
    model = build(args)
    buffer = model.replay_buffer
    print(f"replay: capacity {args.capacity} x {buffer.frame_shape} frames = {buffer.frames.nbytes / 1e9:.2f} GB "
          f"allocated lazily (what a pickle of the whole buffer writes); observations {buffer.obs_shape}")  # fmt: skip
    print(f"{'checkpoint':<34} {'stored':>8} {'MB written':>11} {'MB frames':>10} {'seconds':>8}")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(dir=args.folder) as folder:
        plan = [(f"periodic at {s} steps", s) for s in args.steps] + [
            ("SIGTERM after the last periodic", args.steps[-1] + args.after)
        ]
        for label, steps in plan:
            fill(model, steps - model.num_timesteps, rng)
            start = time.perf_counter()
            path = save_checkpoint(model, folder, keep=2)
            seconds = time.perf_counter() - start
            written, frames = new_bytes(path)
            print(
                f"{label:<34} {buffer.size():>8} {written / 1e6:>11.1f} {frames / 1e6:>10.1f} {seconds:>8.2f}"
            )


if __name__ == "__main__":
    main()
