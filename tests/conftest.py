"""Shared test setup: tests marked ``gpu`` are skipped without CUDA, ``native_bf16`` without a CPU that
computes bfloat16 natively; the ``one_torch_thread`` fixture; the ``installed`` fixture (this checkout's
wheel in a fresh venv, built once per suite run, whatever the number of pytest-xdist workers). What the
test files share besides fixtures is in tests/helpers.py."""

import os
import time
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


@pytest.fixture(scope="session")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """``(venv, env)``: a fresh venv outside the checkout with this checkout's wheel installed (no
    dependencies; :func:`helpers.build_installed`) and the environment to run its commands in. Built once
    per suite run: under pytest-xdist the first worker to need it builds it into the folder the workers'
    temporary folders share, under a file lock, and the others wait for it and reuse it (pytest-xdist's
    recipe for session fixtures); each build appends its time to ``build.log`` there."""
    from helpers import build_installed, install_env

    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:  # one process: its own basetemp (the parent holds earlier runs' folders too)
        return build_installed(tmp_path_factory.mktemp("install")), install_env()
    from filelock import FileLock  # torch's dependency

    shared = tmp_path_factory.getbasetemp().parent / "installed"  # this run's, shared by its workers
    shared.mkdir(exist_ok=True)
    done, failed = shared / "complete", shared / "failed.txt"
    with FileLock(str(shared / "build.lock")):
        if failed.is_file():
            pytest.fail(f"building the wheel failed in another worker:\n{failed.read_text()}", pytrace=False)
        if not done.is_file():
            start = time.perf_counter()
            try:
                build_installed(shared)
            except Exception as error:
                failed.write_text(str(error))
                raise
            with open(shared / "build.log", "a") as log:
                log.write(f"{worker}: built in {time.perf_counter() - start:.1f} s\n")
            done.touch()
    return shared / "venv", install_env()
