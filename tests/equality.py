"""Recursive bitwise equality of run states (dicts, lists, tensors, arrays), for the resume tests."""

import numpy as np
import torch as th


def assert_equal(a, b, path="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_equal(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, th.Tensor):
        assert th.equal(a, b), f"{path} differs by {(a.double() - b.double()).abs().max().item()}"
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), path
    else:
        assert a == b, f"{path}: {a} != {b}"
