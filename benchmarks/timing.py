"""What every benchmark shares: timing a call on a device, counting its dispatches, and the table of
median ms and ratios.

Importing it sets ``torch._inductor.config.cpp.enable_kernel_profile``, so that every C++ kernel a
model compiled afterwards launches is a profiler event :func:`dispatches` can count.
"""

from __future__ import annotations

import argparse
import platform
import re
import statistics
import time
from collections.abc import Callable

import torch as th
from torch._inductor import config as inductor_config
from torch.profiler import ProfilerActivity, profile

from sb3_alix.fast_path import retain_freed_memory

inductor_config.cpp.enable_kernel_profile = True
KERNEL = re.compile(r"(graph_\d+_)?cpp_|triton_")
"""Profiler events of compiled kernels: inductor's C++ kernels on the CPU (``graph_0_cpp_fused_relu_1``),
the launch of its Triton kernels on CUDA (``triton_poi_fused_add_0``)."""
GRAPH_LAUNCH = "cudaGraphLaunch"


def synced(device: str, fn: Callable, *args) -> float:
    """Seconds of ``fn(*args)``, the device's queue drained before and after (``device`` ``"cuda"``)."""
    if device == "cuda":
        th.cuda.synchronize()
    start = time.perf_counter()
    fn(*args)
    if device == "cuda":
        th.cuda.synchronize()
    return time.perf_counter() - start


def _dispatch(event) -> bool:
    name = event.name
    return event.device_type == th.autograd.DeviceType.CPU and (
        name.startswith("aten::") or KERNEL.match(name) is not None or name == GRAPH_LAUNCH
    )


def dispatches(fn: Callable[[], object]) -> int:
    """How many ops and kernels ``fn()`` dispatches, counted under ``torch.profiler``: its top-level
    aten ops (no aten op above them: an op's inner ops do not count; a custom op such as
    ``sb3_alix::lix_mix`` is not one, the aten ops it calls are) and the kernels its compiled graphs
    launch (a fused C++ or Triton kernel is one, a replayed CUDA graph one ``cudaGraphLaunch``). On a
    GPU each of them costs a launch, whatever its FLOPs."""
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if th.cuda.is_available() else [])
    with profile(activities=activities) as prof:
        fn()
    count = 0
    for event in prof.events():
        parent = event.cpu_parent
        while parent is not None and not _dispatch(parent):
            parent = parent.cpu_parent
        count += _dispatch(event) and parent is None
    return count


def print_ratio_table(
    title: str,
    times: dict[str, list[float]],
    baseline: str,
    label: str,
    counts: dict[str, float] | None = None,
) -> None:
    """``times`` maps a row name to its measured seconds; ratios are medians over ``baseline``'s;
    ``counts``: a column of dispatches per call (:func:`dispatches`) for the rows it has."""
    base = statistics.median(times[baseline])
    width = max(30, *(len(name) + 2 for name in times))
    print(title)
    extra = f"{'dispatches':>12}" if counts is not None else ""
    print(f"{label:<{width}}{'ms (median)':>12}{'x ' + baseline.split(' ')[0]:>14}{extra}")
    for name, samples in times.items():
        median = statistics.median(samples)
        row = f"{name:<{width}}{median * 1000:>12.1f}{median / base:>14.2f}"
        if counts is not None and name in counts:
            row += f"{counts[name]:>12.0f}"
        print(row)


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
