"""Comparing dataset items, for tests of loaders that must return exactly the base's items."""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any


def assert_same_item(item: Mapping[str, Any], reference: Mapping[str, Any]) -> None:
    """Raise AssertionError naming the first key where ``item`` differs from ``reference``:
    the same keys in the same order, the same type per value, and tensors of the same
    dtype, shape and values (``torch.equal``); other values compared with ``==``."""
    assert list(item) == list(reference), f"keys {list(item)} != {list(reference)}"
    torch = sys.modules.get("torch")  # a tensor in the item means torch is imported
    for key, value in reference.items():
        got = item[key]
        assert type(got) is type(value), f"{key}: {type(got).__name__} != {type(value).__name__}"
        if torch is not None and isinstance(value, torch.Tensor):
            assert got.dtype == value.dtype, f"{key}: dtype {got.dtype} != {value.dtype}"
            assert got.shape == value.shape, f"{key}: shape {tuple(got.shape)} != {value.shape}"
            assert torch.equal(got, value), f"{key}: values differ"
        else:
            assert got == value, f"{key}: {got!r} != {value!r}"
