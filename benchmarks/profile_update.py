"""Where one TD3ALIX update's time goes on this CPU, and what an agent step costs (dmc-cheetah-run).

    python benchmarks/profile_update.py [--batch 256] [--updates 5] [--precision float32|bf16]
                                        [--channels-last] [--hidden-dim 1024] [--env-steps 50] [--no-retain]

A ``TD3ALIX`` (A-LIX, the paper's settings) trains from a replay of random transitions (as
``bench_td3.py``); ``--updates`` updates run under ``torch.profiler`` and every microsecond of them
is given to one part:

* ``convs``: the encoder's convolutions and ReLUs, forward and backward (with bf16, their casts);
* ``LIX mixing``: the A-LIX layers' shift sampling and mixing, forward and backward;
* ``ND + dual step``: ND of the final map's gradient and the Adam step on ``S`` (in backward);
* ``encoder, other``: pixel scaling and the map's layout/precision conversions;
* ``Q/actor heads``: trunks, actor and Q MLPs of the critic, its target and the actor, both passes;
* ``optimizer steps``: Adam's ``step`` and ``zero_grad``, and gradient accumulation into ``.grad``;
* ``replay sampling``: ``replay_buffer.sample``, the batch built and moved to the device;
* ``other``: losses, the TD target's arithmetic, the Polyak update, logging, Python in between.

A part's time is the self time of the ops it ran: forward ops are attributed to the module that
ran them (``record_function`` ranges opened by module hooks), backward ops to the module of the
forward op that made their autograd node (matched by sequence number). The profiler's own overhead
is inside these times; the unprofiled ms per update (median of ``--updates``) is printed beside.
Then an agent step, timed directly over ``--env-steps`` steps: the env's step (physics + rendering
the pixels) and acting (``model.predict``), and the shares of one ``train_freq`` cycle
(``train_freq`` = 2 agent steps + 1 update). CPU only: on a GPU the host-side times would not be the device's.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch as th
from bench_td3 import FILLED, fill
from stable_baselines3.common.logger import configure
from timing import allocator_setting, check_positive, machine
from torch import nn
from torch.profiler import ProfilerActivity, profile, record_function

import sb3_alix.envs  # noqa: F401
from sb3_alix.layers import LIX, NDProbe
from sb3_alix.td3_alix import TD3ALIX

UPDATE = "profiled update"
PARTS = (
    "convs",
    "LIX mixing",
    "ND + dual step",
    "encoder, other",
    "Q/actor heads",
    "optimizer steps",
    "replay sampling",
    "other",
)
BACKWARD = "autograd::engine::evaluate_function: "


def label_modules(model: TD3ALIX) -> list:
    """Forward hooks opening a ``record_function`` named after each module's part; returns the handles."""
    open_ranges: list = []

    def enter(name: str) -> Callable:
        def hook(module, inputs) -> None:
            open_ranges.append(record_function(name))
            open_ranges[-1].__enter__()

        return hook

    def leave(module, inputs, output) -> None:
        open_ranges.pop().__exit__(None, None, None)

    parts: list[tuple[nn.Module, str]] = [(model.encoder, "encoder, other")]
    for module in model.encoder.convs:
        if isinstance(module, nn.Conv2d | nn.ReLU):
            parts.append((module, "convs"))
        elif isinstance(module, LIX):
            parts.append((module, "LIX mixing"))
        elif isinstance(module, NDProbe):
            parts.append((module, "ND + dual step"))
    parts += [(m, "Q/actor heads") for m in (model.actor, model.critic, model.critic_target)]
    handles = []
    for module, name in parts:
        handles += [module.register_forward_pre_hook(enter(name)), module.register_forward_hook(leave)]
    return handles


def labelled(fn: Callable, name: str) -> Callable:
    def wrapper(*args, **kwargs):
        with record_function(name):
            return fn(*args, **kwargs)

    return wrapper


def part_of(event, forward_part: dict[int, str]) -> str | None:
    """The part an event's own time belongs to: the nearest enclosing labelled range, backward node
    (by its forward op's part) or optimizer call; ``None`` outside the profiled updates."""
    while event is not None:
        name = event.name
        if name in PARTS:
            return name
        if name.startswith(BACKWARD):
            if "AccumulateGrad" in name:
                return "optimizer steps"
            return forward_part.get(event.sequence_nr, "other")
        if name.startswith("Optimizer."):
            return "optimizer steps"
        if name == UPDATE:
            return "other"
        event = event.cpu_parent
    return None


def in_backward(event) -> bool:
    while event is not None:
        if event.name.startswith(BACKWARD):
            return True
        event = event.cpu_parent
    return False


def profiled_updates(model: TD3ALIX, batch: int, updates: int) -> list:
    """The profiler's events of ``updates`` updates (each in a range named :data:`UPDATE`), by start."""
    handles = label_modules(model)
    model.replay_buffer.sample = labelled(model.replay_buffer.sample, "replay sampling")
    try:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(updates):
                with record_function(UPDATE):
                    model.train(gradient_steps=1, batch_size=batch)
    finally:
        for handle in handles:
            handle.remove()
        del model.replay_buffer.sample  # the class's method again
    return sorted(prof.events(), key=lambda e: e.time_range.start)


def attribute(events: list, updates: int) -> dict[str, float]:
    """Milliseconds per update of each part: every event's self time given to its :func:`part_of`."""
    forward_part: dict[int, str] = {}
    for event in events:  # the last forward op of a sequence number made its autograd node
        if event.sequence_nr >= 0 and not in_backward(event):
            forward_part[event.sequence_nr] = part_of(event.cpu_parent, {}) or "other"
    ms: dict[str, float] = defaultdict(float)
    for event in events:
        part = part_of(event, forward_part)
        if part is not None:
            ms[part] += event.self_cpu_time_total / 1000 / updates
    return {part: ms[part] for part in PARTS}


def agent_step_ms(model: TD3ALIX, steps: int) -> tuple[float, float]:
    """Median ms of the env's step and of acting (``model.predict``) over ``steps`` agent steps."""
    env = model.env
    obs = env.reset()
    env_ms, act_ms = [], []
    for _ in range(steps):
        start = time.perf_counter()
        action, _ = model.predict(obs, deterministic=False)
        act_ms.append((time.perf_counter() - start) * 1000)
        start = time.perf_counter()
        obs, *_ = env.step(action)
        env_ms.append((time.perf_counter() - start) * 1000)
    return statistics.median(env_ms), statistics.median(act_ms)


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``argv``: ``sys.argv[1:]`` if ``None``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--updates", type=int, default=5, help="profiled (and unprofiled) updates")
    parser.add_argument("--precision", choices=("float32", "bf16"), default="float32")
    parser.add_argument("--channels-last", action="store_true")
    parser.add_argument("--hidden-dim", type=int, default=1024, help="actor and Q MLP width (1024)")
    parser.add_argument("--env-steps", type=int, default=50, help="agent steps timed")
    parser.add_argument("--no-retain", action="store_true", help="keep glibc's default allocator setting")
    args = parser.parse_args(argv)
    check_positive(parser, args, "batch", "updates", "hidden_dim", "env_steps")
    return args


def main() -> None:
    args = arguments()
    allocator = allocator_setting(retain=not args.no_retain)
    th.manual_seed(0)
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("dmc-cheetah-run"),
        buffer_size=1000,
        learning_starts=0,
        batch_size=args.batch,
        seed=0,
        device="cpu",
        precision=args.precision,
        channels_last=args.channels_last,
        policy_kwargs=dict(hidden_dim=args.hidden_dim),
    )
    fill(model, FILLED, np.random.default_rng(0))
    model.set_logger(configure(None, [""]))
    model.train(gradient_steps=1, batch_size=args.batch)  # warm-up
    plain_ms = []
    for _ in range(args.updates):
        start = time.perf_counter()
        model.train(gradient_steps=1, batch_size=args.batch)
        plain_ms.append((time.perf_counter() - start) * 1000)
    parts = attribute(profiled_updates(model, args.batch, args.updates), args.updates)
    total = sum(parts.values())

    fast = f"precision {args.precision}, channels_last {args.channels_last}"
    print(f"one TD3ALIX update, dmc-cheetah-run, batch {args.batch}, {fast}; {machine('cpu')}; {allocator}")
    print(f"{'part':<22}{'ms':>10}{'% of update':>14}")
    for part, ms in parts.items():
        print(f"{part:<22}{ms:>10.1f}{100 * ms / total:>14.1f}")
    print(f"{'update (profiled)':<22}{total:>10.1f}{100.0:>14.1f}")
    print(f"{'update (unprofiled)':<22}{statistics.median(plain_ms):>10.1f}")

    env_ms, act_ms = agent_step_ms(model, args.env_steps)
    steps = model.train_freq.frequency
    cycle = {"env step + render": steps * env_ms, "acting (predict)": steps * act_ms}
    cycle["update"] = statistics.median(plain_ms)
    cycle_ms = sum(cycle.values())
    print()
    print(f"one train_freq cycle: {steps} agent steps + 1 update (agent steps: median of {args.env_steps})")
    print(f"{'part':<22}{'ms per step':>12}{'ms per cycle':>14}{'% of cycle':>12}")
    for part, ms in cycle.items():
        per_step = "" if part == "update" else f"{ms / steps:.1f}"
        print(f"{part:<22}{per_step:>12}{ms:>14.1f}{100 * ms / cycle_ms:>12.1f}")


if __name__ == "__main__":
    main()
