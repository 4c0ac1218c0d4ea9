"""Shared test setup: tests marked ``gpu`` are skipped without CUDA, ``native_bf16`` without a CPU that
computes bfloat16 natively; the ``one_torch_thread`` fixture."""

from pathlib import Path

import pytest
import torch as th


def native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX); elsewhere torch emulates it,
    some 5x slower than float32."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    needs_cuda = pytest.mark.skip(reason="needs CUDA")
    needs_bf16 = pytest.mark.skip(reason="needs a CPU with native bfloat16 (AVX512-BF16 or AMX)")
    cuda, bf16 = th.cuda.is_available(), native_bf16()
    for item in items:
        if item.get_closest_marker("gpu") is not None and not cuda:
            item.add_marker(needs_cuda)
        if item.get_closest_marker("native_bf16") is not None and not bf16:
            item.add_marker(needs_bf16)


@pytest.fixture
def one_torch_thread():
    """One torch thread during the test, the previous count restored after: small convs on a shared,
    oversubscribed CPU run many times faster with one thread."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
