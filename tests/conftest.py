"""Shared test setup: tests marked ``gpu`` are skipped without CUDA; the ``one_torch_thread`` fixture."""

import pytest
import torch as th


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if th.cuda.is_available():
        return
    needs_cuda = pytest.mark.skip(reason="needs CUDA")
    for item in items:
        if item.get_closest_marker("gpu") is not None:
            item.add_marker(needs_cuda)


@pytest.fixture
def one_torch_thread():
    """One torch thread during the test, the previous count restored after: small convs on a shared,
    oversubscribed CPU run many times faster with one thread."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
