"""The converter's passes keep the collector off pre-existing objects, and restore it."""

from __future__ import annotations

import gc

import pytest

from frtc_data.convert.heap import frozen_heap


class _Node:
    def __init__(self) -> None:
        self.me = self


def test_old_objects_are_frozen_inside_and_handed_back_afterwards():
    old = [_Node()]
    with frozen_heap():
        assert gc.get_freeze_count() > len(old)
        cycle = _Node()  # made inside: still collected
        del cycle
        assert gc.collect() >= 1
    assert gc.get_freeze_count() == 0


def test_nested_blocks_unfreeze_once_at_the_outermost_end():
    with frozen_heap():
        with frozen_heap():
            pass
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0


def test_an_error_inside_still_unfreezes():
    with pytest.raises(KeyError), frozen_heap():
        raise KeyError("boom")
    assert gc.get_freeze_count() == 0
