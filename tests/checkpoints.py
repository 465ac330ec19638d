"""Exact comparison of checkpointed state: nested dicts and lists of tensors and plain values."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase


def assert_same_state(expected: Any, actual: Any, path: str = "state") -> None:
    """Every key, length, tensor (dtype, shape and value, bit for bit) and value of ``expected``
    is in ``actual``; ``path`` names the first difference."""
    if isinstance(expected, TensorDictBase):
        assert isinstance(actual, TensorDictBase), path
        assert_same_state(expected.to_dict(), actual.to_dict(), path)
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and expected.keys() == actual.keys(), path
        for key, value in expected.items():
            assert_same_state(value, actual[key], f"{path}.{key}")
    elif isinstance(expected, (list, tuple)):
        assert isinstance(actual, (list, tuple)) and len(expected) == len(actual), path
        for index, (value, other) in enumerate(zip(expected, actual)):
            assert_same_state(value, other, f"{path}[{index}]")
    elif isinstance(expected, torch.Tensor):
        torch.testing.assert_close(actual, expected, rtol=0, atol=0, equal_nan=True, msg=path)
    elif isinstance(expected, np.ndarray):
        np.testing.assert_array_equal(actual, expected, err_msg=path)
    else:
        assert actual == expected, path
