"""End-to-end agent steps/s and ms per update: DQNALIX (float32 and fast path) vs DER vs SB3 DQN on Pong.

    python benchmarks/bench_dqn.py [--steps 300] [--repeats 3] [--device auto] [--threads N]

All four learn ``atari100k-pong`` (4x84x84 uint8) with table 7's schedule shortened: ``learning_starts``
steps of random play, then ``--steps`` agent steps with 2 updates each (batch 32). Runs are
interleaved round-robin so machine noise hits all alike. Steps/s counts the learning phase only (env +
acting + updates); ms/update is the median over all updates of each agent. Also prints replay bytes
per transition against one 84x84 grayscale frame (7056 bytes). ``dqn_alix fast`` is DQNALIX with
``precision="bf16"`` and ``channels_last=True``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.logger import configure
from timing import TimedTrain

import sb3_alix.envs  # noqa: F401
from sb3_alix.dqn_alix import DER, DQNALIX

FRAME_BYTES = 84 * 84


def build(name: str, buffer_size: int, learning_starts: int, device: str):
    env = gym.make("atari100k-pong")
    common = dict(
        buffer_size=buffer_size, learning_starts=learning_starts, batch_size=32, seed=0, device=device
    )
    if name == "sb3_dqn":
        model = DQN("CnnPolicy", env, train_freq=1, gradient_steps=2, target_update_interval=1, **common)
    elif name == "dqn_alix fast":
        model = DQNALIX("CnnPolicy", env, precision="bf16", channels_last=True, **common)
    else:
        model = {"dqn_alix": DQNALIX, "der": DER}[name]("CnnPolicy", env, **common)
    model.set_logger(configure(None, []))
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="learning agent steps per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--learning-starts", type=int, default=200)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    args = parser.parse_args()
    if args.threads is not None:
        th.set_num_threads(args.threads)
    names = ("dqn_alix", "dqn_alix fast", "der", "sb3_dqn")
    buffer_size = args.learning_starts + args.steps * (args.repeats + 1) + 10
    models = {n: build(n, buffer_size, args.learning_starts, args.device) for n in names}
    timers = {}
    for name, model in models.items():
        model.learn(args.learning_starts + 1)  # random warm-up fills the buffer
        timers[name] = model.train = TimedTrain(model, sync=True)
    rates: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            rates[name].append(args.steps / (time.perf_counter() - start))

    device = next(iter(models.values())).device
    print(
        f"atari100k-pong, batch 32, 2 updates per agent step, device {device}, torch threads {th.get_num_threads()}"
    )
    print(f"{'agent':<14} {'agent steps/s':>14} {'ms/update':>10} {'replay B/transition':>20} {'/ frame':>8}")
    for name, model in models.items():
        replay = model.replay_buffer
        per_transition = (
            replay.nbytes / replay.buffer_size
            if hasattr(replay, "frames")
            else sum(a.nbytes for a in vars(replay).values() if hasattr(a, "nbytes") and a.ndim)
            / replay.buffer_size
        )
        print(
            f"{name:<14} {statistics.median(rates[name]):>14.1f} {1000 * statistics.median(timers[name].seconds):>10.1f} "
            f"{per_transition:>20.0f} {per_transition / FRAME_BYTES:>8.2f}"
        )


if __name__ == "__main__":
    main()
