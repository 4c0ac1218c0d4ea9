"""Frames per second of whole TD3ALIX training runs on dmc-cheetah-run: env steps, replay and updates.

    python benchmarks/bench_e2e.py [--updates 100] [--repeats 4] [--learning-starts 2000]
                                   [--batch 256] [--hidden-dim 1024] [--device cpu] [--no-retain]

Four agents learn with ``model.learn`` at the paper's settings (the ``TD3ALIX`` defaults: batch 256,
one update every 2 agent steps, 3-step returns, Adam 1e-4): ``td3_alix`` and ``td3_noaug``, each in
float32 and with the fast path (``precision="bf16"``, ``channels_last=True``). Frames count physics
frames: agent steps times the env's action repeat (2).

Only learning is timed. ``td3_alix float32`` first takes ``--learning-starts`` uniform random steps
(2000, the paper's 4000 seed frames), untimed; the other agents get a copy of that replay
(``save_replay_buffer`` / ``load_replay_buffer``) and ``learning_starts=0``, so the random phase runs
once instead of four times (their exploration std then follows its schedule from step 0, not
from ``--learning-starts``: at 2000, a 0.4% larger std, at the same cost). The replay's capacity is
what the run stores (the paper's 1M would only change which addresses a sample reads; it would need
21 GB per agent). Each agent then learns one untimed update (allocations, first-call costs), then
``--repeats`` chunks of ``--updates / --repeats`` updates (2 agent steps each), interleaved
round-robin so machine noise hits all alike. ``--hidden-dim`` other than 1024 is for smoke tests.

Prints per agent: frames/s (total frames over total seconds of its chunks), the ratio to
``td3_alix float32``, and the milliseconds per update spent in ``train()`` (host time: no device
synchronisation is added, so on CUDA it is the launch cost plus whatever ``train()`` waits for),
then the target: fast-path ``td3_alix`` >= 1.5x the frames/s of float32 ``td3_alix``.
"""

from __future__ import annotations

import argparse
import inspect
import tempfile
import time
from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.logger import configure
from timing import TimedTrain, allocator_setting, check_positive, machine, print_targets

import sb3_alix.envs  # noqa: F401
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

ENV = "dmc-cheetah-run"
AGENTS = {
    "td3_alix float32": (TD3ALIX, {}),
    "td3_alix bf16 + channels_last": (TD3ALIX, dict(precision="bf16", channels_last=True)),
    "td3_noaug float32": (TD3NoAug, {}),
    "td3_noaug bf16 + channels_last": (TD3NoAug, dict(precision="bf16", channels_last=True)),
}
BASELINE = "td3_alix float32"


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``argv``: ``sys.argv[1:]`` if ``None``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=100, help="timed updates per agent")
    parser.add_argument("--repeats", type=int, default=4, help="chunks the timed updates are split into")
    parser.add_argument("--learning-starts", type=int, default=2000, help="random agent steps first")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--hidden-dim", type=int, default=1024, help="actor and Q MLP width (1024)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--no-retain", action="store_true", help="keep glibc's default allocator setting")
    args = parser.parse_args(argv)
    check_positive(parser, args, "updates", "repeats", "learning_starts", "batch", "hidden_dim")
    if args.updates % args.repeats:
        parser.error(f"--updates ({args.updates}) must be a multiple of --repeats ({args.repeats})")
    return args


def main() -> None:
    args = arguments()
    allocator = allocator_setting(retain=not args.no_retain)

    train_freq = inspect.signature(TD3ALIX).parameters["train_freq"].default  # agent steps per update
    models = {}
    for name, (cls, fast) in AGENTS.items():
        steps = args.learning_starts if name == BASELINE else 0
        model = cls(
            "CnnPolicy",
            gym.make(ENV),
            # the warm-up, one untimed update and the timed ones, with room to spare
            buffer_size=args.learning_starts + train_freq * (args.updates + 1) + 10,
            learning_starts=steps,
            batch_size=args.batch,
            seed=0,
            device=args.device,
            policy_kwargs=dict(hidden_dim=args.hidden_dim),
            **fast,
        )
        model.set_logger(configure(None, []))
        models[name] = model
    models[BASELINE].learn(args.learning_starts)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "replay.pkl"
        models[BASELINE].save_replay_buffer(path)
        for name, model in models.items():
            if name != BASELINE:
                model.load_replay_buffer(path)

    timers = {}
    for name, model in models.items():
        model.learn(train_freq, reset_num_timesteps=False)  # one untimed update
        timers[name] = model.train = TimedTrain(model, sync=False)
    chunk_steps = train_freq * args.updates // args.repeats
    seconds = {name: 0.0 for name in models}
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(chunk_steps, reset_num_timesteps=False)
            seconds[name] += time.perf_counter() - start

    repeat = models[BASELINE].env.get_attr("action_repeat")[0]
    frames = args.updates * train_freq * repeat
    rate = {name: frames / s for name, s in seconds.items()}
    print(
        f"{ENV}: frames/s while learning ({args.updates} updates, {frames} frames per agent, batch "
        f"{args.batch}, MLPs {args.hidden_dim} wide, after {args.learning_starts} random agent steps), "
        f"device {args.device}, "
        f"{machine(args.device)}; {allocator}"
    )
    print(f"{'agent':<32}{'frames/s':>10}{'x ' + BASELINE:>20}{'train() ms/update':>20}")
    for name in models:
        ms = 1000 * sum(timers[name].seconds) / len(timers[name].seconds)
        print(f"{name:<32}{rate[name]:>10.1f}{rate[name] / rate[BASELINE]:>20.2f}{ms:>20.1f}")
    print()
    fast = rate["td3_alix bf16 + channels_last"] / rate[BASELINE]
    print_targets([("td3_alix fast path (bf16 + channels_last) frames/s / float32", fast, ">=", 1.5)])


if __name__ == "__main__":
    main()
