"""What every benchmark shares: timing a call on a device, and the table of median ms and ratios."""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import torch as th

from sb3_alix.fast_path import retain_freed_memory


def synced(device: str, fn: Callable, *args) -> float:
    """Seconds of ``fn(*args)``, the device's queue drained before and after (``device`` ``"cuda"``)."""
    if device == "cuda":
        th.cuda.synchronize()
    start = time.perf_counter()
    fn(*args)
    if device == "cuda":
        th.cuda.synchronize()
    return time.perf_counter() - start


def print_ratio_table(title: str, times: dict[str, list[float]], baseline: str, label: str) -> None:
    """``times`` maps a row name to its measured seconds; ratios are medians over ``baseline``'s."""
    base = statistics.median(times[baseline])
    width = max(30, *(len(name) + 2 for name in times))
    print(title)
    print(f"{label:<{width}}{'ms (median)':>12}{'x ' + baseline.split(' ')[0]:>14}")
    for name, samples in times.items():
        median = statistics.median(samples)
        print(f"{name:<{width}}{median * 1000:>12.1f}{median / base:>14.2f}")


def print_targets(targets: list[tuple[str, float, str, float]]) -> None:
    """One line per ``(what, measured ratio, "<=" or ">=", bound)``, saying whether it is met."""
    print("targets")
    width = max(len(what) for what, *_ in targets) + 2
    for what, ratio, op, bound in targets:
        met = ratio <= bound if op == "<=" else ratio >= bound
        print(f"{what:<{width}}{ratio:>7.2f}  target {op} {bound:.2f}  {'met' if met else 'NOT met'}")


def machine(device: str) -> str:
    """torch version, the device (the CPU's model name on a CPU) and torch's CPU threads."""
    if device == "cuda":
        name = th.cuda.get_device_name()
    else:
        models = [line.split(":", 1)[1].strip() for line in _cpuinfo() if line.startswith("model name")]
        name = models[0] if models else platform.processor() or "CPU"
    return f"torch {th.__version__}, {name}, {th.get_num_threads()} torch CPU threads"


def _cpuinfo() -> list[str]:
    try:
        with open("/proc/cpuinfo") as f:
            return f.readlines()
    except OSError:
        return []


def allocator_setting(retain: bool) -> str:
    """Applies :func:`sb3_alix.fast_path.retain_freed_memory` if ``retain``; says what is in effect."""
    if not retain:
        return "glibc's default allocator (--no-retain)"
    if retain_freed_memory():
        return "retain_freed_memory() on"
    return "retain_freed_memory() unavailable (not glibc): the C library's default allocator"


class TimedTrain:
    """Stands in for ``model.train`` (``model.train = TimedTrain(model, sync)``) and records the
    seconds per gradient step of each call; ``sync``: drain a CUDA queue before and after each."""

    def __init__(self, model, sync: bool) -> None:
        self.train, self.seconds = model.train, []
        self.device = model.device.type if sync else "cpu"

    def __call__(self, gradient_steps: int, batch_size: int) -> None:
        self.seconds.append(synced(self.device, self.train, gradient_steps, batch_size) / gradient_steps)


def check_positive(parser: argparse.ArgumentParser, args: argparse.Namespace, *flags: str) -> None:
    """``parser.error`` (one line, exit 2) for the first of ``flags`` (``dest`` names) below 1."""
    for flag in flags:
        if getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be >= 1, got {getattr(args, flag)}")
