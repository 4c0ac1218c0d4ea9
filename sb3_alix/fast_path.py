"""Opt-in fast paths of the encoder (``ALIXCnn``), and the CPU allocator setting the CLI uses.

* ``precision="bf16"``: the conv stack (convs, ReLUs, the LIX mixing) runs under a bfloat16
  :func:`torch.autocast` of the input's device; the weights stay float32 (autocast casts them per
  op) and the encoder returns float32 features, so the trunks, the heads, the losses, ND and ``S``
  are computed in float32 as before. ND reads a bfloat16 gradient but averages it in float32.
* ``channels_last=True``: the conv weights and the conv stack's input are in channels-last memory
  format (NHWC strides), which oneDNN and cuDNN convolve faster; the maths is the same.
* :func:`retain_freed_memory`: glibc returns every freed block of 128 KiB or more to the operating
  system and page-faults a fresh one on the next allocation, which on a CPU costs as much as a pass
  over the tensor; keeping freed memory in the process heap changes no result (see
  docs/performance.md for the measured effect).

Float32 in contiguous format is the default, bitwise what it always was.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util

import torch as th

PRECISIONS = ("float32", "bf16")

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_INT_MAX = 2**31 - 1  # mallopt takes a C int


def autocast(device: th.device, precision: str) -> contextlib.AbstractContextManager:
    """bfloat16 autocast on ``device`` for ``precision="bf16"``; a no-op block for ``"float32"``."""
    if precision == "float32":
        return contextlib.nullcontext()
    return th.autocast(device.type, dtype=th.bfloat16)


def memory_format(channels_last: bool) -> th.memory_format:
    return th.channels_last if channels_last else th.contiguous_format


def retain_freed_memory() -> bool:
    """Keep freed heap memory in the process for reuse (glibc ``mallopt``), so that the multi-MB
    activations of every update are not page-faulted afresh; results are unchanged.

    Raises the size above which glibc serves an allocation by ``mmap`` (default 128 KiB, growing to
    at most 32 MiB) to 2 GiB, so that a DrQ-v2 feature map (55 MB at batch 256) comes from the heap,
    and stops glibc trimming the heap. The process keeps its peak heap size until it exits. Returns ``False`` (doing nothing) where the C library is not glibc.
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _INT_MAX) and mallopt(_M_TRIM_THRESHOLD, _INT_MAX))
