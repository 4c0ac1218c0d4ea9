"""Frames per second of whole TD3ALIX training runs: env steps, replay and updates.

    python benchmarks/bench_e2e.py [--env dmc-cheetah-run] [--rows eager,fast,compiled,compiled-fast]
                                   [--updates 100] [--repeats 4] [--learning-starts 2000]
                                   [--batch 256] [--hidden-dim 1024] [--device cpu] [--no-retain]

``td3_alix`` and ``td3_noaug`` learn on ``--env`` (``dmc-cheetah-run``; ``pixel-reach`` for a cheap
run) with ``model.learn`` at the paper's settings (the ``TD3ALIX`` defaults: batch 256, one update
every 2 agent steps, 3-step returns, Adam 1e-4), each with every switch set ``--rows`` chooses
(``bench_td3.VARIANTS``: eager float32, the fast path ``precision="bf16"`` + ``channels_last=True``,
``compile=True``, compiled + fast path; default all). Frames count env frames: agent steps times the
env's action repeat (2 on DMC, 1 on the fixtures).

Only learning is timed. The first agent (``td3_alix float32`` by default) first takes
``--learning-starts`` uniform random steps (2000, the paper's 4000 seed frames), untimed; the other
agents get a copy of that replay (``save_replay_buffer`` / ``load_replay_buffer``) and
``learning_starts=0``, so the random phase runs once instead of once per agent (their exploration
std then follows its schedule from step 0, not from ``--learning-starts``: at 2000, a 0.4% larger
std, at the same cost). The replay's capacity is what the run stores (the paper's 1M would only
change which addresses a sample reads; it would need 21 GB per agent). Each agent then learns
:data:`WARMUP_UPDATES` untimed updates (allocations, first-call costs; a compiled agent compiles
its graphs there), then ``--repeats`` chunks of ``--updates / --repeats`` updates (2 agent steps
each), interleaved round-robin so machine noise hits all alike. ``--hidden-dim`` other than 1024 is
for smoke tests.

Prints per agent: frames/s (total frames over total seconds of its chunks), the ratio to
``td3_alix float32`` (else the first row), and the milliseconds per update spent in ``train()``
(host time: no device synchronisation is added, so on CUDA it is the launch cost plus whatever
``train()`` waits for), then the targets whose rows ran: fast-path ``td3_alix`` >= 1.5x the
frames/s of float32 ``td3_alix``, and the fastest switch set of ``td3_alix`` (named) >= 2.6x.
"""

from __future__ import annotations

import argparse
import inspect
import tempfile
import time
from pathlib import Path

import gymnasium as gym
from bench_td3 import VARIANTS, env_id, rows
from stable_baselines3.common.logger import configure
from timing import TimedTrain, allocator_setting, check_positive, machine, print_targets

import sb3_alix.envs  # noqa: F401
from sb3_alix.evaluation.suites import suite_of
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

BASELINE = "td3_alix float32"
WARMUP_UPDATES = 2  # compiled: its graphs compile at the first update, CUDA graphs record at the second
FAST_BOUND = 1.5  # fast-path td3_alix frames/s over BASELINE's
FASTEST_BOUND = 2.6  # the fastest td3_alix switch set's frames/s over BASELINE's


def agents(variants: tuple[str, ...]) -> dict[str, tuple[type[TD3ALIX], dict]]:
    """Row name: (class, switches) of ``td3_alix`` then ``td3_noaug`` in each of ``variants``."""
    return {
        f"{key} {VARIANTS[variant][0]}": (cls, VARIANTS[variant][1])
        for key, cls in (("td3_alix", TD3ALIX), ("td3_noaug", TD3NoAug))
        for variant in variants
    }


def targets(rate: dict[str, float]) -> list[tuple[str, float, str, float]]:
    """The targets of the rows in ``rate`` (frames/s, ``BASELINE`` among them), as ``print_targets`` takes
    them: the fast path's, if it ran, and the fastest ``td3_alix`` switch set's (named; ``BASELINE`` too)."""
    fast = f"td3_alix {VARIANTS['fast'][0]}"
    fastest = max((name for name in rate if name.startswith("td3_alix")), key=rate.get)
    found = [
        (
            f"fastest switch set ({fastest}) frames/s / float32",
            rate[fastest] / rate[BASELINE],
            ">=",
            FASTEST_BOUND,
        )
    ]
    if fast in rate:
        found.insert(0, (f"{fast} frames/s / float32", rate[fast] / rate[BASELINE], ">=", FAST_BOUND))
    return found


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``argv``: ``sys.argv[1:]`` if ``None``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", type=env_id, default="dmc-cheetah-run")
    parser.add_argument(
        "--rows", type=rows, default=tuple(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}"
    )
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
    for name, (cls, switches) in agents(args.rows).items():
        steps = args.learning_starts if not models else 0
        model = cls(
            "CnnPolicy",
            gym.make(args.env),
            # the warm-up, the untimed updates and the timed ones, with room to spare
            buffer_size=args.learning_starts + train_freq * (args.updates + WARMUP_UPDATES) + 10,
            learning_starts=steps,
            batch_size=args.batch,
            seed=0,
            device=args.device,
            policy_kwargs=dict(hidden_dim=args.hidden_dim),
            **switches,
        )
        model.set_logger(configure(None, []))
        models[name] = model
    first, *others = models.values()
    first.learn(args.learning_starts)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "replay.pkl"
        first.save_replay_buffer(path)
        for model in others:
            model.load_replay_buffer(path)

    timers = {}
    for name, model in models.items():
        model.learn(train_freq * WARMUP_UPDATES, reset_num_timesteps=False)  # untimed updates
        timers[name] = model.train = TimedTrain(model, sync=False)
    chunk_steps = train_freq * args.updates // args.repeats
    seconds = {name: 0.0 for name in models}
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(chunk_steps, reset_num_timesteps=False)
            seconds[name] += time.perf_counter() - start

    frames = args.updates * train_freq * suite_of(args.env).action_repeat()
    rate = {name: frames / s for name, s in seconds.items()}
    baseline = BASELINE if BASELINE in rate else next(iter(rate))
    print(
        f"{args.env}: frames/s while learning ({args.updates} updates, {frames} frames per agent, batch "
        f"{args.batch}, MLPs {args.hidden_dim} wide, after {args.learning_starts} random agent steps), "
        f"device {args.device}, "
        f"{machine(args.device)}; {allocator}"
    )
    width = max(32, *(len(name) + 2 for name in models))
    print(
        f"{'agent':<{width}}{'frames/s':>10}{'x ' + baseline:>{len(baseline) + 4}}{'train() ms/update':>20}"
    )
    for name in models:
        ms = 1000 * sum(timers[name].seconds) / len(timers[name].seconds)
        ratio = rate[name] / rate[baseline]
        print(f"{name:<{width}}{rate[name]:>10.1f}{ratio:>{len(baseline) + 4}.2f}{ms:>20.1f}")
    if BASELINE in rate:
        print()
        print_targets(targets(rate))


if __name__ == "__main__":
    main()
