"""Cost of one TD3ALIX update against the same agent without a regulariser and stock SB3 TD3.

    python benchmarks/bench_td3.py [--batch 256] [--repeats 5]

All three train on the same 9x84x84 observations and 6-d actions (dmc-cheetah-run's spaces),
from replay buffers filled with the same random transitions; updates are interleaved round-robin
so machine noise hits all alike. Target (issue 3): A-LIX at most 1.3x the no-regulariser update
(the authors' code measured 1.55x on this CPU).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.logger import configure
from timing import print_ratio_table

import sb3_alix.envs  # noqa: F401
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug


def fill(model, n: int, rng: np.random.Generator) -> None:
    """``n`` random transitions with a valid frame-stack structure, episodes of 100 steps."""
    space = model.observation_space
    frames = rng.integers(0, 256, size=(n + 3, 3, *space.shape[1:]), dtype=np.uint8)
    for t in range(n):
        start = t - t % 100
        obs = np.concatenate([frames[max(start, t - k)] for k in (2, 1, 0)])
        next_obs = np.concatenate([frames[max(start, t + 1 - k)] for k in (2, 1, 0)])
        if t % 100 == 0:
            obs = np.concatenate([frames[t]] * 3)
            next_obs = np.concatenate([frames[t], frames[t], frames[t + 1]])
        action = rng.uniform(-1, 1, size=(1, *model.action_space.shape)).astype(np.float32)
        done = np.array([t % 100 == 99])
        infos = [{"TimeLimit.truncated": bool(done[0])}]
        model.replay_buffer.add(obs[None], next_obs[None], action, rng.random(1), done, infos)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    env = gym.make("dmc-cheetah-run")
    common = dict(buffer_size=1000, learning_starts=0, batch_size=args.batch, seed=0)
    models = {
        "td3_alix (A-LIX)": TD3ALIX("CnnPolicy", env, **common),
        "td3_noaug (no regulariser)": TD3NoAug("CnnPolicy", env, **common),
        "SB3 TD3('CnnPolicy')": TD3("CnnPolicy", env, **common),
    }
    times: dict[str, list[float]] = {name: [] for name in models}
    for model in models.values():
        fill(model, 600, np.random.default_rng(0))
        model.set_logger(configure(None, [""]))
        model.train(gradient_steps=1, batch_size=args.batch)  # warm-up
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.perf_counter()
            # SB3 TD3 updates its actor every policy_delay=2 critic updates: time 2 of its steps
            # per 2 of ours so both include the same number of actor updates
            model.train(gradient_steps=2, batch_size=args.batch)
            times[name].append((time.perf_counter() - start) / 2)
    title = f"ms per update, batch {args.batch}, torch {th.__version__}, {th.get_num_threads()} threads"
    print_ratio_table(title, times, baseline="td3_noaug (no regulariser)", label="agent")


if __name__ == "__main__":
    main()
